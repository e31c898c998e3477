"""The paper's presets (torch-free, a leaf): every `conf/experiment/<name>.yaml` with an (algo, net) grid
(`hydra.sweeper.params`) is one, its grid read as `Arm`s, the unit the report compares. `PRESETS` is their run
order: the training presets, smallest grid first (whole presets, and their parts of the report, finish early; the
paper's central stability test first), then those that evaluate other presets' checkpoints (`job: generalize`).
The schema (`scale.presets`), the runner (`peglab reproduce`) and the aggregator all read them here; each has its
part of the report in `peglab/aggregate/experiments/<name>.py`."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import yaml
from omegaconf import OmegaConf

from peglab.locations import CONF_DIR
from peglab.names import JOB_GENERALIZE


@dataclass(frozen=True)
class Arm:
    """One (algo, actor width, critic width, variant): a line of a figure; seeds are its replicates. The variant
    is what the arm's cells override beyond what every cell of the folder shares (`Pool.common`), e.g.
    `algo.lr=0.0003`: a `-m algo.lr=1e-4,3e-4` sweep gives two arms."""

    algo: str
    actor: int
    critic: int
    variant: str = ""

    @property
    def label(self) -> str:
        net = f"3x{self.actor}" if self.actor == self.critic else f"3x{self.actor}/3x{self.critic}"
        return f"{self.algo} {net}" + (f" [{self.variant}]" if self.variant else "")


@functools.cache
def _net_option(option: str) -> tuple[int, int]:
    """(actor, critic) of a net option (`critic: ${.actor}` resolves as Hydra resolves it)."""
    node = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "net" / f"{option}.yaml"), resolve=True)
    return int(node["actor"]), int(node["critic"])


def _net_options() -> list[str]:
    """conf/net's options, by name."""
    return sorted(p.stem for p in (CONF_DIR / "net").glob("*.yaml"))


def net_option(actor: int, critic: int) -> str:
    """The conf/net option of an (actor, critic) pair, the first by name where several are; ValueError if none."""
    options = _net_options()
    for option in options:
        if _net_option(option) == (actor, critic):
            return option
    raise ValueError(f"no conf/net option has actor={actor} and critic={critic}; the options: {', '.join(options)}")


def _options(value: object) -> list[str]:
    return [v.strip().strip("'\"") for v in str(value).split(",") if v.strip()]


@functools.cache
def _experiment(name: str) -> dict:
    """The experiment YAML as read (cached: conf/ does not change under a running process; callers never edit it)."""
    return yaml.safe_load((CONF_DIR / "experiment" / f"{name}.yaml").read_text()) or {}


def _grid(node: dict) -> dict | None:
    params = ((node.get("hydra") or {}).get("sweeper") or {}).get("params") or {}
    return params if "algo" in params and "net" in params else None


def preset_arms(experiment: str) -> list[Arm]:
    """The (algo, net) grid of a preset, in its order."""
    params = _grid(_experiment(experiment))
    if params is None:
        raise ValueError(f"conf/experiment/{experiment}.yaml has no (algo, net) grid: it is not a preset")
    return [Arm(a, *_net_option(n)) for a in _options(params["algo"]) for n in _options(params["net"])]


WIDE_SPLIT_MIN_WIDTH = 128  # scale.arms: from this width an arm's seeds run one process each (no group gain)


def arm_of(entry: str) -> tuple[str, str, Arm]:
    """A `scale.arms` entry, "algo:net" (a conf/net option) with the seeds it trains after an optional "@"
    (`entry_seeds`), as (algo, net option, its Arm); ValueError otherwise."""
    algo, sep, net = str(entry).partition("@")[0].partition(":")
    options = _net_options()
    if not sep or not algo or net not in options:
        raise ValueError(f"{entry!r} is not an arm: write it algo:net or algo:net@seeds (e.g. cppo:512@1+2), net "
                         f"one of {', '.join(options)}")
    return algo, net, Arm(algo, *_net_option(net))


def entry_seeds(entry: str, seeds: list[int]) -> list[int]:
    """The seeds a `scale.arms` entry trains: those after its "@", joined by "+" ("cppo:512@1+2": 1 and 2), in
    `seeds`' order; without "@" every one of `seeds` (the scale's). ValueError for a seed not in `seeds`. A wide
    arm may so run its first seed before another arm's and its others later (a narrow arm trains its seeds as one
    replicate group: validation refuses "@" there)."""
    _, at, text = str(entry).partition("@")
    if not at:
        return list(seeds)
    try:
        named = {int(s) for s in text.split("+")}
    except ValueError:
        raise ValueError(f"{entry!r}: the seeds after @ are integers joined by + (e.g. @0 or @1+2)") from None
    if not named <= set(seeds):
        raise ValueError(f"{entry!r}: seeds {sorted(named - set(seeds))} are not in scale.seeds={list(seeds)}")
    return [s for s in seeds if s in named]


def planned_seeds(arms: list[str] | None, seeds: list[int]) -> dict[tuple[str, int, int], list[int]]:
    """(algo, actor, critic) -> the seeds `scale.arms` trains of it, over all its entries, in `seeds`' order
    (empty for None: every arm trains `seeds`)."""
    out: dict[tuple[str, int, int], set[int]] = {}
    for e in arms or []:
        a = arm_of(e)[2]
        out.setdefault((a.algo, a.actor, a.critic), set()).update(entry_seeds(e, seeds))
    return {k: [s for s in seeds if s in v] for k, v in out.items()}


def selected_arms(experiment: str, arms: list[str] | None) -> list[Arm]:
    """The preset's grid, narrowed to `arms` (a scale's `scale.arms`; None: the whole grid), in the grid's order."""
    grid = preset_arms(experiment)
    if arms is None:
        return grid
    keep = {arm_of(e)[2] for e in arms}
    return [a for a in grid if a in keep]


def evaluates_checkpoints(experiment: str) -> bool:
    """The preset trains nothing: it evaluates other presets' cells' checkpoints (`job: generalize`)."""
    return _experiment(experiment).get("job") == JOB_GENERALIZE


def _presets() -> tuple[str, ...]:
    names = [p.stem for p in (CONF_DIR / "experiment").glob("*.yaml") if _grid(_experiment(p.stem))]
    return tuple(sorted(names, key=lambda n: (evaluates_checkpoints(n), len(preset_arms(n)), n)))


PRESETS = _presets()


def trained_by(experiment: str, presets: list[str]) -> list[str]:
    """Those of `presets` that train every (algo, net) cell the checkpoint-evaluating `experiment` reads."""
    needed = {(a.algo, a.actor, a.critic) for a in preset_arms(experiment)}
    return [p for p in presets if not evaluates_checkpoints(p)
            and needed <= {(a.algo, a.actor, a.critic) for a in preset_arms(p)}]
