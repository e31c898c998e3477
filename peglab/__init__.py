"""peglab: reproduce and extend "Example When Local Optimal Policies Contain Unstable Control" (Song, Slotine,
Pham): PPO, C-PPO, the PI baseline and the stability audit on a batched peg-touching task."""

__version__ = "0.1.0"


def conf_dir():
    """The config tree Hydra composes: the copy an installed wheel carries (peglab/conf/), else the repo's conf/
    (a checkout or an editable install: the source the repo edits)."""
    from pathlib import Path

    here = Path(__file__).resolve().parent
    installed = here / "conf"
    return installed if (installed / "config.yaml").is_file() else here.parent / "conf"
