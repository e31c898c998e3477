"""Typed run configuration: the schema every composed config is checked against.

Types live here, values and their one-line comments live in `conf/*.yaml`, once: a field without a YAML value is
`MISSING` (composition fails naming it), so schema and YAML cannot disagree; the exceptions are C-PPO's
`algos.cppo.ConstraintConfig` (its docstring says why) and the learners' settings (null where an algorithm's learner
does not read them: `AlgoConfig`). Each algorithm's own section and each learner's settings come from their registry
modules (`peglab.algos`). Hydra composes the YAML onto `RunConfig` (so a typo'd key or a wrong type fails at
composition); `peglab.schema.validation.validate()` then checks the cross-field rules and raises a `ValueError` naming
the key, the value and what is allowed, before any work starts. Nothing below this module imports Hydra: code takes a
`RunConfig` (or one of its parts) and explicit paths.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Optional

from omegaconf import MISSING

from peglab import names
from peglab.algos import LEARNERS, SECTIONS
from peglab.algos.registry import without_unread
from peglab.envs import TaskConfig
from peglab.runtime.speedups import Speedups
from peglab.schema.checks import fail, plain
from peglab.schema.presets import PRESETS

# Choice keys are StrEnums: Hydra refuses a typo when it composes the config (`--cfg job` included), naming the
# allowed values, and each member compares and formats as its string.
Logger = StrEnum("Logger", ["none", "csv", "tensorboard", "wandb"])
ProgressMode = StrEnum("ProgressMode", ["auto", "bar", "log", "none"])
Distribution = StrEnum("Distribution", ["train", "shifted"])
Job = StrEnum("Job", list(names.JOBS))
Activation = StrEnum("Activation", ["tanh"])
Init = StrEnum("Init", list(names.NET_INITS))  # baselines PPO2's ortho_init, or PyTorch's nn.Linear default

DISTRIBUTIONS = tuple(m.value for m in Distribution)
MAX_SEED = 10**9  # training generators use seeds below this; evaluation generators use seeds at or above it
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")  # `name`: one folder under out_dir


def _algo_config() -> type:
    """`AlgoConfig`: what every algorithm's `algo` section holds (`name`, `integral_input`), each registered
    learner's settings as flat keys (`peglab.algos.LEARNERS`: PPO's `lr`, `clip_epsilon`, ...), and one section per
    registered algorithm family that brings one (`peglab.algos.SECTIONS`: `constraint` for C-PPO, `pi` for the PI
    baseline). A learner's key is null unless the algo's YAML gives it: `validation` refuses it set for an
    algorithm its learner does not train (algo=pi has none) and missing for one it does."""
    fields: list[tuple[str, Any, Any]] = [("name", str, field(default=MISSING)),  # a registry name, checked
                                          ("integral_input", bool, field(default=MISSING))]  # by validation
    for learner in LEARNERS.values():
        hints = typing.get_type_hints(learner.settings)
        for f in dataclasses.fields(learner.settings):
            if f.name not in {name for name, _, _ in fields}:
                fields.append((f.name, Optional[hints[f.name]], field(default=None)))  # noqa: UP045
    fields += [(name, Optional[kind], field(default=None)) for name, kind in SECTIONS.items()]  # noqa: UP045
    cls = dataclasses.make_dataclass("AlgoConfig", fields)
    cls.__module__ = __name__  # pickles (and reads) as peglab.config.AlgoConfig
    return cls


AlgoConfig = _algo_config()


@dataclass
class NetConfig:
    actor: int = MISSING
    critic: int = MISSING
    depth: int = MISSING
    activation: Activation = MISSING
    init: Init = MISSING  # the unconstrained networks' initialisation (nets.init_mlp)


@dataclass
class WideBudget:
    """A scale's smaller budget for its widest cells (peglab.schema.budget): scale=tiny's, so that the smoke test's
    3x128 .. 3x512 cells cost about what its 3x32 ones do."""
    min_width: int = MISSING  # a cell whose actor or critic has at least this many units per layer runs it
    episodes: int = MISSING  # scale.episodes for those cells
    marks: list[int] = MISSING  # their scale.checkpoint_marks and scale.eval_marks (and generalization_episode)
    num_envs: int = MISSING  # their env.num_envs (a budget below 16 episodes needs fewer than 16 envs)
    eval_trajectories: int = MISSING  # their scale.eval_trajectories
    audit_samples: int = MISSING  # their audit.samples


@dataclass
class ScaleConfig:
    name: str = MISSING
    episodes: int = MISSING
    checkpoint_marks: list[int] = MISSING
    eval_marks: list[int] = MISSING
    eval_trajectories: int = MISSING
    eval_distributions: list[Distribution] = MISSING
    seeds: list[int] = MISSING  # the seeds a preset sweeps (`seed` is one cell's)
    generalization_episode: int = MISSING  # experiment=generalization evaluates the checkpoint of this episode
    # steps of the test trajectory's tail kept to classify a failure (peglab.evaluation.failures)
    failure_window: int = MISSING
    # the presets `make reproduce-paper` runs at this scale (peglab.schema.presets.PRESETS, run in that order); default
    # all (cells written before the key existed read as such)
    presets: list[str] = field(default_factory=lambda: list(PRESETS))
    wide: Optional[WideBudget] = None  # noqa: UP045  the widest cells' budget (peglab.schema.budget); none: every cell
    # runs the values above
    arms: Optional[list[str]] = None  # noqa: UP045  "algo:net" entries of the presets' grids, in the order
    # `peglab reproduce` runs them (and the only arms its report expects); none: every arm of each preset


@dataclass
class AuditConfig:
    samples: int = MISSING
    contact_fraction: float = MISSING
    x_spread: float = MISSING
    force_min: float = MISSING
    sigma_spread: list[float] = MISSING
    newton_iters: int = MISSING
    newton_tol: float = MISSING
    rho_tol: float = MISSING
    cert_rtol: float = MISSING
    distributions: list[Distribution] = MISSING


@dataclass
class LandscapeConfig:
    p_range: list[float] = MISSING
    q_range: list[float] = MISSING
    n_p: int = MISSING
    n_q: int = MISSING
    trajectories: int = MISSING


@dataclass
class RunConfig:
    env: TaskConfig = field(default_factory=TaskConfig)  # the task's own section (peglab.envs), by env.name
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    net: NetConfig = field(default_factory=NetConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    audit: AuditConfig = field(default_factory=AuditConfig)
    landscape: LandscapeConfig = field(default_factory=LandscapeConfig)
    job: Job = MISSING
    seed: Any = MISSING  # one training seed, or a list of them: a replicate group trained in one process
    eval_seed: int = MISSING
    final_window: int = MISSING
    device: str = MISSING
    threads: str = MISSING  # auto or a count: peglab.runtime.threads
    compile: str = "false"  # auto, true or false: peglab.runtime.compiling (cells written before the key read as eager)
    # each speed-up's switch (peglab.runtime.speedups); cells written before the section read as all on, which they ran
    speedups: Speedups = field(default_factory=Speedups)
    name: str = MISSING
    out_dir: str = MISSING
    logger: Logger = MISSING
    progress: ProgressMode = MISSING
    restart: bool = MISSING  # true: move a cell folder that holds another config aside and start the cell afresh
    objective: str = "eval_return/train"  # what a cell returns to an optimising sweeper (peglab.cells.objective); cells
    # written before the key read the default

    @property
    def steps_per_env(self) -> int:
        """Steps each of the `num_envs` parallel envs runs per collected batch (0: not trained, nothing collected)."""
        return (self.algo.frames_per_batch or 0) // self.env.num_envs


def group_seeds(cfg: RunConfig) -> list[int]:
    """The seeds `cfg.seed` names: `seed=3` one cell, `seed=[0,1,2]` a replicate group of three cells trained in
    one process (peglab.learning.replicas); ValueError naming the key for anything else."""
    raw = cfg.seed
    values = list(raw) if isinstance(raw, (list, tuple)) else [raw]
    if not values or any(isinstance(v, bool) or not isinstance(v, int) for v in values):
        fail("seed", raw, "must be an integer seed or a non-empty list of them, e.g. seed=3 or seed=[0,1,2]")
    if len(set(values)) != len(values):
        fail("seed", raw, "a replicate group's seeds must be distinct")
    return values


def solo(cfg: RunConfig, seed: int) -> RunConfig:
    """The config of one seed's cell of a group: `cfg` with `seed` that seed (what its config.yaml holds)."""
    return dataclasses.replace(cfg, seed=int(seed))


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config (or one of its sections) as plain YAML-able values: choices as their strings; a RunConfig without
    the learner keys its algorithm does not read (what its config.yaml holds: algo=pi's has no `lr`)."""
    out = plain(dataclasses.asdict(cfg))
    return without_unread(out) if isinstance(cfg, RunConfig) else out
