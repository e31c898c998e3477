"""Typed run configuration: the schema every composed config is checked against.

Types live here, values and their one-line comments live in `conf/*.yaml`, once: a field without a YAML value is
`MISSING` (composition fails naming it), so schema and YAML cannot disagree; the one exception is
`ConstraintConfig` (its docstring says why). Hydra composes the YAML onto
`RunConfig` (so a typo'd key or a wrong type fails at composition); `validate()` then checks the cross-field rules
and raises a `ValueError` naming the key, the value and what is allowed, before any work starts. Nothing below this
module imports Hydra: code takes a `RunConfig` (or one of its parts) and explicit paths.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

from omegaconf import MISSING

from peglab import names
from peglab.algos import ALGOS, spec
from peglab.compiling import parse as parse_compile
from peglab.stability.bounds import certified_bounds
from peglab.threads import parse as parse_threads

# Choice keys are StrEnums: Hydra refuses a typo when it composes the config (`--cfg job` included), naming the
# allowed values, and each member compares and formats as its string.
ActionMode = StrEnum("ActionMode", ["absolute", "incremental"])
DuPenalty = StrEnum("DuPenalty", ["norm", "squared"])
Logger = StrEnum("Logger", ["none", "csv", "tensorboard", "wandb"])
ProgressMode = StrEnum("ProgressMode", ["auto", "bar", "log", "none"])
Distribution = StrEnum("Distribution", ["train", "shifted"])
Job = StrEnum("Job", ["cell", "landscape", "generalize"])
# The paper's presets in the order `make reproduce-paper` runs them: stability first (its C-PPO job is the longest
# of a sweep, and generalization reads its checkpoints), then the cells it does not share
Preset = StrEnum("Preset", ["stability", "terminal_constraint", "overfitting", "generalization"])
Algo = StrEnum("Algo", list(ALGOS))  # the registry's names (peglab.algos)
Activation = StrEnum("Activation", ["tanh"])
Init = StrEnum("Init", list(names.NET_INITS))  # baselines PPO2's ortho_init, or PyTorch's nn.Linear default
EnvName = StrEnum("EnvName", ["peg"])

ACTION_MODES = tuple(ActionMode)
DU_PENALTIES = tuple(DuPenalty)
LOGGERS = tuple(Logger)
PROGRESS = tuple(ProgressMode)
DISTRIBUTIONS = tuple(m.value for m in Distribution)
JOBS = tuple(Job)
PRESETS = tuple(m.value for m in Preset)
INITS = tuple(m.value for m in Init)
MAX_SEED = 10**9  # training generators use seeds below this; evaluation generators use seeds at or above it
INIT_LOG_STD_RANGE = (-10.0, 2.0)  # exp(2) = 7.4 already spans the widest clip box; below exp(-10) nothing explores
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")  # `name`: one folder under out_dir


class ConfigWarning(UserWarning):
    """A config that runs but probably not as meant (each key warned about once per process)."""


_WARNED: set[str] = set()


@dataclass
class ShiftConfig:
    tau_rel: float = MISSING
    K_rel: float = MISSING
    K_sur_rel: float = MISSING
    K_sur_min: float = MISSING


@dataclass
class EnvConfig:
    name: EnvName = MISSING
    dt: float = MISSING
    tau_x: float = MISSING
    tau_z: float = MISSING
    K1_range: list[float] = MISSING
    K2_range: list[float] = MISSING
    K_sur_range: list[float] = MISSING
    x_d_range: list[float] = MISSING
    f_d_range: list[float] = MISSING
    x0_range: list[float] = MISSING
    z0_range: list[float] = MISSING
    u_x_clip: list[float] = MISSING
    u_z_clip: list[float] = MISSING
    w_du: float = MISSING
    du_penalty: DuPenalty = MISSING
    action_mode: ActionMode = MISSING
    train_horizon: int = MISSING
    test_horizon: int = MISSING
    num_envs: int = MISSING
    shift: ShiftConfig = field(default_factory=ShiftConfig)


@dataclass
class ConstraintConfig:
    """C-PPO's constrained actor (design §6): per channel u_c = b_c + H_c(e_c + lam_c sigma_c), h_lo <= H_c' <= h_hi.

    The one section whose values live here rather than in YAML: two consumers read them, `algo=cppo` (its
    `constraint: {}` takes them, cppo_robust overrides two) and the stability audit of every other policy, which
    checks against C-PPO's certified set (train.audit_bounds) without an algo config to read it from."""

    certify_for: Distribution = Distribution.train  # train: K_sur <= K_sur_range max, nominal tau | shifted: the
    # generalisation test's range
    theta: list[float] = field(default_factory=lambda: [0.9, 0.9])  # margin per channel (x, f): h_hi = theta x
    # the certified limit; paper leaves open; chosen: 0.9
    h_lo: list[float] = field(default_factory=lambda: [0.5, 0.01])  # lower slope bounds (x, f): strict
    # contraction and a unique goal equilibrium (design §6.2)
    init_std: float = 0.5  # std of the raw monotone-net weights at init (larger saturates the net, design §6.3)
    alpha0: float = 0.3  # initial gain knob m_c in (0, 1): initial slope h_lo + alpha0 (h_hi - h_lo)
    in_scale: list[float] = field(default_factory=lambda: [1.0, 5.0])  # fixed input scale of N_x, N_f (leaves the
    # bound unchanged)
    bias: list[float] = field(default_factory=lambda: [2.0, 0.0])  # initial b_x, b_z (mid of the x range; surface)


@dataclass
class PIGains:
    """The classical PI controller u_c = bias_c + kp_c e_c + ki_c sigma_c, channels (x, f)."""

    kp: list[float] = MISSING
    ki: list[float] = MISSING
    bias: list[float] = MISSING


@dataclass
class AlgoConfig:
    name: Algo = MISSING
    integral_input: bool = MISSING
    frames_per_batch: int = MISSING
    num_epochs: int = MISSING
    num_minibatches: int = MISSING
    lr: float = MISSING
    adam_eps: float = MISSING
    clip_epsilon: float = MISSING
    clip_value: bool = MISSING
    vf_coef: float = MISSING
    entropy_coeff: float = MISSING
    max_grad_norm: float = MISSING
    gamma: float = MISSING
    lmbda: float = MISSING
    normalize_advantage: bool = MISSING
    init_log_std: float = MISSING
    constraint: ConstraintConfig | None = None  # C-PPO only
    pi: PIGains | None = None  # the PI baseline only

    @property
    def minibatch_size(self) -> int:
        return self.frames_per_batch // self.num_minibatches

    @property
    def critic_coeff(self) -> float:
        """TorchRL's weight on its l2 value loss `(V - R)^2`: baselines' `vf_coef` weighs `0.5 (V - R)^2`."""
        return 0.5 * self.vf_coef


@dataclass
class NetConfig:
    actor: int = MISSING
    critic: int = MISSING
    depth: int = MISSING
    activation: Activation = MISSING
    init: Init = MISSING  # the unconstrained networks' initialisation (nets.init_mlp)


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
    failure_window: int = MISSING  # steps of the test trajectory's tail kept to classify a failure (peglab.failures)
    # the presets `make reproduce-paper` runs at this scale (peglab.reproduce); default all (cells written before
    # the key existed read as such)
    presets: list[Preset] = field(default_factory=lambda: list(Preset))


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
    env: EnvConfig = field(default_factory=EnvConfig)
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
    threads: str = MISSING  # auto or a count: peglab.threads
    compile: str = "false"  # auto, true or false: peglab.compiling (cells written before the key read as eager)
    name: str = MISSING
    out_dir: str = MISSING
    logger: Logger = MISSING
    progress: ProgressMode = MISSING
    restart: bool = MISSING  # true: move a cell folder that holds another config aside and start the cell afresh

    @property
    def steps_per_env(self) -> int:
        """Steps each of the `num_envs` parallel envs runs per collected batch."""
        return self.algo.frames_per_batch // self.env.num_envs


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ValueError(f"config key '{key}' = {_plain(value)!r} is invalid: {allowed}")


def _warn(key: str, message: str) -> None:
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(f"config key '{key}': {message}", ConfigWarning, stacklevel=3)


def _check_positive(key: str, value: float) -> None:
    if not value > 0:
        _fail(key, value, "must be > 0")


def _check_within(key: str, value: float, lo: float, hi: float, *, open_lo: bool = False,
                  open_hi: bool = False) -> None:
    if (value <= lo if open_lo else value < lo) or (value >= hi if open_hi else value > hi):
        _fail(key, value, f"must lie in {'(' if open_lo else '['}{lo}, {hi}{')' if open_hi else ']'}")


def _check_range(key: str, value: list[float]) -> None:
    if len(value) != 2:
        _fail(key, value, "must be a [low, high] pair")
    if value[0] > value[1]:
        _fail(key, value, f"low {value[0]} is above high {value[1]}")


def _check_marks(key: str, marks: list[int], episodes: int) -> None:
    if list(marks) != sorted(set(marks)):
        _fail(key, marks, "must be strictly increasing")
    for m in marks:
        if not 0 < m <= episodes:
            _fail(key, marks, f"every mark must lie in (0, scale.episodes={episodes}]")


def check_finite(node: Any, key: str = "") -> None:
    """Every float in a config (lists included) is finite: nan or inf would train or evaluate nonsense."""
    if dataclasses.is_dataclass(node):
        for f in dataclasses.fields(node):
            check_finite(getattr(node, f.name), f"{key}.{f.name}" if key else f.name)
        return
    if isinstance(node, float) and not math.isfinite(node):
        _fail(key, node, "must be a finite number")
    if isinstance(node, list) and any(isinstance(v, float) and not math.isfinite(v) for v in node):
        _fail(key, node, "every entry must be a finite number")


def check_name(name: str) -> None:
    if not NAME_PATTERN.match(name) or name in (".", ".."):
        _fail("name", name, "must be one folder name (letters, digits, _ . + -; no '/', not '.' or '..'): "
              "it is the folder under out_dir that holds this run's cells")


def check_device(device: str) -> None:
    """`device` names a torch device peglab runs on: cpu, cuda or cuda:N (whether this machine has it is checked
    when a cell starts: peglab.device.resolve_device)."""
    if not re.fullmatch(r"cpu|cuda(:\d+)?", device):
        _fail("device", device, "allowed values are cpu, cuda or cuda:N")


def validate_env(env: EnvConfig, final_window: int) -> None:
    for key in ("dt", "tau_x", "tau_z"):
        _check_positive(f"env.{key}", getattr(env, key))
    if env.w_du < 0:
        _fail("env.w_du", env.w_du, "must be >= 0")
    for key in ("tau_x", "tau_z"):
        if getattr(env, key) <= env.dt:
            _fail(f"env.{key}", getattr(env, key), f"must exceed env.dt={env.dt} (Euler step of a first-order lag)")
    for key in ("K1_range", "K2_range", "K_sur_range", "x_d_range", "f_d_range", "x0_range", "z0_range",
                "u_x_clip", "u_z_clip"):
        _check_range(f"env.{key}", getattr(env, key))
    if env.K_sur_range[0] <= 0:
        _fail("env.K_sur_range", env.K_sur_range, "surface stiffness must be > 0")
    if env.f_d_range[1] >= 0:
        _fail("env.f_d_range", env.f_d_range, "desired forces must be < 0 (compressive force is negative)")
    lo, hi = env.u_x_clip
    if env.x_d_range[0] < lo or env.x_d_range[1] > hi:
        _fail("env.x_d_range", env.x_d_range, f"goals must lie inside the position box env.u_x_clip={env.u_x_clip} "
              "(the peg cannot settle outside it)")
    if env.x0_range[0] < lo or env.x0_range[1] > hi:
        _warn("env.x0_range", f"{env.x0_range} starts pegs outside the position box env.u_x_clip={env.u_x_clip}")
    if env.z0_range[0] < env.u_z_clip[0] or env.z0_range[1] > env.u_z_clip[1]:
        _warn("env.z0_range", f"{env.z0_range} starts pegs outside the height box env.u_z_clip={env.u_z_clip}")
    g_max = max(map(abs, env.K1_range)) + max(map(abs, env.K2_range))  # |g(x)| <= |K1| + |K2|
    deepest = env.K_sur_range[0] * (env.u_z_clip[0] - g_max)  # the softest surface, pressed as far as the box allows
    if env.f_d_range[0] < deepest:
        _warn("env.f_d_range", f"{env.f_d_range} asks for forces below {deepest:.4g}, which the softest surface "
              f"(K_sur={env.K_sur_range[0]}) cannot give within env.u_z_clip={env.u_z_clip}")
    for key in ("train_horizon", "test_horizon", "num_envs"):
        _check_positive(f"env.{key}", getattr(env, key))
    if env.test_horizon < final_window:
        _fail("env.test_horizon", env.test_horizon, f"must be >= final_window={final_window}")
    for key in ("tau_rel", "K_rel"):
        value = getattr(env.shift, key)
        if not 0 <= value < 1:
            _fail(f"env.shift.{key}", value, "must lie in [0, 1) so the shifted parameter keeps its sign")
    if env.shift.K_sur_rel < 0:
        _fail("env.shift.K_sur_rel", env.shift.K_sur_rel, "must be >= 0")
    if env.shift.K_sur_min >= env.K_sur_range[1] * (1 + env.shift.K_sur_rel):
        _fail("env.shift.K_sur_min", env.shift.K_sur_min, "no shifted K_sur can exceed it")


def validate_algo(algo: AlgoConfig, env: EnvConfig) -> None:
    entry = spec(algo.name)
    for key in ("frames_per_batch", "num_epochs", "num_minibatches", "adam_eps", "max_grad_norm"):
        _check_positive(f"algo.{key}", getattr(algo, key))
    _check_within("algo.lr", algo.lr, 0, 1, open_lo=True)
    _check_within("algo.clip_epsilon", algo.clip_epsilon, 0, 1, open_lo=True, open_hi=True)
    _check_within("algo.init_log_std", algo.init_log_std, *INIT_LOG_STD_RANGE)
    for key in ("vf_coef", "entropy_coeff"):
        if getattr(algo, key) < 0:
            _fail(f"algo.{key}", getattr(algo, key), "must be >= 0")
    for key in ("gamma", "lmbda"):
        _check_within(f"algo.{key}", getattr(algo, key), 0, 1)
    if algo.frames_per_batch % env.num_envs:
        _fail("algo.frames_per_batch", algo.frames_per_batch,
              f"must be a multiple of env.num_envs={env.num_envs} (each env runs the same number of steps)")
    if algo.frames_per_batch % algo.num_minibatches:
        _fail("algo.num_minibatches", algo.num_minibatches,
              f"must divide algo.frames_per_batch={algo.frames_per_batch} into equal minibatches")
    if entry.needs_integral and not algo.integral_input:
        _fail("algo.integral_input", False, f"algo={algo.name} reads [e, sigma]: must be true")
    if entry.constrained:
        if algo.constraint is None:
            _fail("algo.constraint", None, f"algo={algo.name} needs its constraint section (see conf/algo/cppo.yaml)")
        if env.action_mode != ActionMode.absolute:
            _fail("env.action_mode", env.action_mode, f"algo={algo.name} is certified for absolute commands only")
        validate_constraint(algo.constraint, env)
    if algo.name == Algo.pi:
        if algo.pi is None:
            _fail("algo.pi", None, "algo=pi needs its gains (see conf/algo/pi.yaml)")
        for key in ("kp", "ki", "bias"):
            if len(getattr(algo.pi, key)) != 2:
                _fail(f"algo.pi.{key}", getattr(algo.pi, key), "must give one value per channel (x, f)")


def validate_constraint(c: ConstraintConfig, env: EnvConfig) -> None:
    for key in ("theta", "h_lo", "in_scale", "bias"):
        if len(getattr(c, key)) != 2:
            _fail(f"algo.constraint.{key}", getattr(c, key), "must give one value per channel (x, f)")
    for key in ("init_std", "alpha0"):
        _check_positive(f"algo.constraint.{key}", getattr(c, key))
    if not c.alpha0 < 1:
        _fail("algo.constraint.alpha0", c.alpha0, "must lie in (0, 1)")
    certified_bounds(env, c)  # raises if the bounds leave the certified region


def validate_net(net: NetConfig) -> None:
    for key in ("actor", "critic", "depth"):
        _check_positive(f"net.{key}", getattr(net, key))


def validate_scale(scale: ScaleConfig, job: str) -> None:
    _check_positive("scale.episodes", scale.episodes)
    _check_positive("scale.eval_trajectories", scale.eval_trajectories)
    _check_marks("scale.checkpoint_marks", scale.checkpoint_marks, scale.episodes)
    _check_marks("scale.eval_marks", scale.eval_marks, scale.episodes)
    if not scale.seeds or len(set(scale.seeds)) != len(scale.seeds):
        _fail("scale.seeds", scale.seeds, "must be a non-empty list of distinct seeds")
    for s in scale.seeds:
        if not 0 <= s < MAX_SEED:
            _fail("scale.seeds", scale.seeds, f"every seed must lie in [0, {MAX_SEED})")
    if job == Job.generalize and scale.generalization_episode not in scale.checkpoint_marks:
        _fail("scale.generalization_episode", scale.generalization_episode,
              f"must be one of scale.checkpoint_marks={list(scale.checkpoint_marks)} (its checkpoint is evaluated)")
    if not scale.presets or len(set(scale.presets)) != len(scale.presets):
        _fail("scale.presets", scale.presets, f"must be a non-empty list of distinct presets of {list(PRESETS)}")
    if Preset.generalization in scale.presets and Preset.stability not in scale.presets:
        _fail("scale.presets", scale.presets, "generalization evaluates the stability cells: list stability too")
    if scale.failure_window == 1 or scale.failure_window < 0:
        _fail("scale.failure_window", scale.failure_window,
              "must be 0 (no failure classes) or >= 2 steps (a longer window than the test horizon takes it all)")


def validate_audit(au: AuditConfig) -> None:
    for key in ("samples", "newton_iters", "newton_tol", "cert_rtol"):
        _check_positive(f"audit.{key}", getattr(au, key))
    _check_within("audit.contact_fraction", au.contact_fraction, 0, 1)
    if au.x_spread < 0:
        _fail("audit.x_spread", au.x_spread, "must be >= 0")
    if au.force_min >= 0:
        _fail("audit.force_min", au.force_min, "must be < 0 (contact forces are negative)")
    if len(au.sigma_spread) != 2 or min(au.sigma_spread) < 0:
        _fail("audit.sigma_spread", au.sigma_spread, "must be two non-negative spreads (x, f)")


def validate_landscape(la: LandscapeConfig) -> None:
    for key in ("p_range", "q_range"):
        _check_range(f"landscape.{key}", getattr(la, key))
    for key in ("n_p", "n_q", "trajectories"):
        _check_positive(f"landscape.{key}", getattr(la, key))


def validate(cfg: RunConfig) -> RunConfig:
    """Check a composed config section by section, then the rules across sections; return it unchanged or raise
    ValueError naming the key, the value and what is allowed. Torch-free: nothing here touches a device."""
    check_finite(cfg)
    _check_positive("final_window", cfg.final_window)
    validate_env(cfg.env, cfg.final_window)
    validate_algo(cfg.algo, cfg.env)
    validate_net(cfg.net)
    validate_scale(cfg.scale, cfg.job)
    validate_audit(cfg.audit)
    validate_landscape(cfg.landscape)
    if cfg.job == Job.landscape and cfg.algo.name != Algo.pi:
        _fail("algo", cfg.algo.name, "job=landscape sweeps the PI controller's force gains: use algo=pi")
    seeds = group_seeds(cfg)
    for s in seeds:
        if not 0 <= s < MAX_SEED:
            _fail("seed", cfg.seed, f"must lie in [0, {MAX_SEED}) (seeds from {MAX_SEED} on are evaluation seeds)")
    if cfg.eval_seed < MAX_SEED:
        _fail("eval_seed", cfg.eval_seed, f"must be >= {MAX_SEED}, disjoint from every training seed")
    check_name(cfg.name)
    parse_threads(cfg.threads)
    parse_compile(cfg.compile)
    check_device(cfg.device)
    return cfg


def group_seeds(cfg: RunConfig) -> list[int]:
    """The seeds `cfg.seed` names: `seed=3` one cell, `seed=[0,1,2]` a replicate group of three cells trained in
    one process (peglab.replicas); ValueError naming the key for anything else."""
    raw = cfg.seed
    values = list(raw) if isinstance(raw, (list, tuple)) else [raw]
    if not values or any(isinstance(v, bool) or not isinstance(v, int) for v in values):
        _fail("seed", raw, "must be an integer seed or a non-empty list of them, e.g. seed=3 or seed=[0,1,2]")
    if len(set(values)) != len(values):
        _fail("seed", raw, "a replicate group's seeds must be distinct")
    return values


def solo(cfg: RunConfig, seed: int) -> RunConfig:
    """The config of one seed's cell of a group: `cfg` with `seed` that seed (what its config.yaml holds)."""
    return dataclasses.replace(cfg, seed=int(seed))


def _plain(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config (or one of its sections) as plain YAML-able values: choices as their strings."""
    return _plain(dataclasses.asdict(cfg))


def from_dict(data: dict[str, Any]) -> RunConfig:
    """A RunConfig from a plain dict (a cell's config.yaml), type-checked against the schema and validated."""
    from omegaconf import OmegaConf

    return validate(OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RunConfig), data)))
