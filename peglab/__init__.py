"""peglab: reproduce and extend "Example When Local Optimal Policies Contain Unstable Control" (Song, Slotine,
Pham): PPO, C-PPO, the PI baseline and the stability audit on a batched peg-touching task.

The Python API (peglab.api; README "Python API"), imported on first use so that `import peglab` stays light:

    peglab.compose(overrides) -> RunConfig      the validated config the command line would run
    peglab.run(overrides) -> list[Cell]         train and evaluate it, like the command line (one Cell per seed)
    peglab.load_cell(path) -> Cell              any cell folder: .config .status .marks .tables() .policy(mark)
                                                .evaluate(trajectories, distribution, mark) .audit(samples, ...)
"""

__version__ = "0.1.0"

from peglab.locations import conf_dir  # noqa: E402 (the config tree; a leaf module)

__all__ = ["Cell", "compose", "conf_dir", "load_cell", "run"]


def __getattr__(name: str):
    if name in ("Cell", "compose", "load_cell", "run"):
        from peglab import api

        return getattr(api, name)
    raise AttributeError(f"module 'peglab' has no attribute {name!r}")
