"""Typed run configuration: the schema every composed config is checked against.

Types live here, values and their one-line comments live in `conf/*.yaml`, once. Hydra composes the YAML onto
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

from peglab.algos import ALGOS, spec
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
Algo = StrEnum("Algo", list(ALGOS))  # the registry's names (peglab.algos)
Activation = StrEnum("Activation", ["tanh"])
Init = StrEnum("Init", ["orthogonal", "torch_default"])  # baselines PPO2's ortho_init, or PyTorch's nn.Linear default
EnvName = StrEnum("EnvName", ["peg"])

ACTION_MODES = tuple(ActionMode)
DU_PENALTIES = tuple(DuPenalty)
LOGGERS = tuple(Logger)
PROGRESS = tuple(ProgressMode)
DISTRIBUTIONS = tuple(m.value for m in Distribution)
JOBS = tuple(Job)
INITS = tuple(m.value for m in Init)
MAX_SEED = 10**9  # training generators use seeds below this; evaluation generators use seeds at or above it
INIT_LOG_STD_RANGE = (-10.0, 2.0)  # exp(2) = 7.4 already spans the widest clip box; below exp(-10) nothing explores
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")  # `name`: one folder under out_dir


class ConfigWarning(UserWarning):
    """A config that runs but probably not as meant (each key warned about once per process)."""


_WARNED: set[str] = set()


@dataclass
class ShiftConfig:
    tau_rel: float = 0.5
    K_rel: float = 0.5
    K_sur_rel: float = 1.0
    K_sur_min: float = 1.0


@dataclass
class EnvConfig:
    name: EnvName = EnvName.peg
    dt: float = 0.002
    tau_x: float = 0.0437
    tau_z: float = 0.01
    K1_range: list[float] = field(default_factory=lambda: [-0.01, 0.01])
    K2_range: list[float] = field(default_factory=lambda: [-0.01, 0.01])
    K_sur_range: list[float] = field(default_factory=lambda: [1.0, 31.0])
    x_d_range: list[float] = field(default_factory=lambda: [1.2, 2.8])
    f_d_range: list[float] = field(default_factory=lambda: [-2.0, -0.1])
    x0_range: list[float] = field(default_factory=lambda: [1.0, 3.0])
    z0_range: list[float] = field(default_factory=lambda: [0.05, 1.0])
    u_x_clip: list[float] = field(default_factory=lambda: [1.0, 3.0])
    u_z_clip: list[float] = field(default_factory=lambda: [-3.0, 1.0])
    w_du: float = 0.5
    du_penalty: DuPenalty = DuPenalty.norm
    action_mode: ActionMode = ActionMode.absolute
    train_horizon: int = 4000
    test_horizon: int = 8000
    num_envs: int = 16
    shift: ShiftConfig = field(default_factory=ShiftConfig)


@dataclass
class ConstraintConfig:
    """C-PPO's constrained actor (design §6): per channel u_c = b_c + H_c(e_c + lam_c sigma_c), h_lo <= H_c' <= h_hi."""

    certify_for: Distribution = Distribution.train
    theta: list[float] = field(default_factory=lambda: [0.9, 0.9])
    h_lo: list[float] = field(default_factory=lambda: [0.5, 0.01])
    init_std: float = 0.5
    alpha0: float = 0.3
    in_scale: list[float] = field(default_factory=lambda: [1.0, 5.0])
    bias: list[float] = field(default_factory=lambda: [2.0, 0.0])


@dataclass
class PIGains:
    """The classical PI controller u_c = bias_c + kp_c e_c + ki_c sigma_c, channels (x, f)."""

    kp: list[float] = field(default_factory=lambda: [10.0, 0.125])
    ki: list[float] = field(default_factory=lambda: [240.0, 15.6])
    bias: list[float] = field(default_factory=lambda: [2.0, 0.0])


@dataclass
class AlgoConfig:
    name: Algo = Algo.ppo_tc
    integral_input: bool = True
    frames_per_batch: int = 2048
    num_epochs: int = 10
    num_minibatches: int = 4
    lr: float = 1e-4
    adam_eps: float = 1e-5
    clip_epsilon: float = 0.1
    clip_value: bool = True
    vf_coef: float = 1.0
    entropy_coeff: float = 0.0
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    lmbda: float = 0.95
    normalize_advantage: bool = True
    init_log_std: float = 0.0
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
    actor: int = 32
    critic: int = 32
    depth: int = 3
    activation: Activation = Activation.tanh
    init: Init = Init.orthogonal  # the unconstrained networks' initialisation (policy.init_mlp)


@dataclass
class ScaleConfig:
    name: str = "tiny"
    episodes: int = 64
    checkpoint_marks: list[int] = field(default_factory=lambda: [32, 64])
    eval_marks: list[int] = field(default_factory=lambda: [64])
    eval_trajectories: int = 64
    eval_distributions: list[Distribution] = field(default_factory=lambda: [Distribution.train])
    seeds: list[int] = field(default_factory=lambda: [0, 1])  # the seeds a preset sweeps (`seed` is one cell's)
    generalization_episode: int = 32  # experiment=generalization evaluates the checkpoint of this episode
    failure_window: int = 1000  # steps of the test trajectory's tail kept to classify a failure (peglab.failures)


@dataclass
class AuditConfig:
    samples: int = 20000
    contact_fraction: float = 0.5
    x_spread: float = 0.05
    force_min: float = -3.0
    sigma_spread: list[float] = field(default_factory=lambda: [0.001, 0.0005])
    newton_iters: int = 50
    newton_tol: float = 1e-4
    rho_tol: float = 1e-9
    cert_rtol: float = 1e-4
    distributions: list[Distribution] = field(default_factory=lambda: [Distribution.train, Distribution.shifted])


@dataclass
class LandscapeConfig:
    p_range: list[float] = field(default_factory=lambda: [0.0, 0.6])
    q_range: list[float] = field(default_factory=lambda: [5.0, 400.0])
    n_p: int = 25
    n_q: int = 21
    trajectories: int = 64


@dataclass
class RunConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    net: NetConfig = field(default_factory=NetConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    audit: AuditConfig = field(default_factory=AuditConfig)
    landscape: LandscapeConfig = field(default_factory=LandscapeConfig)
    job: Job = Job.cell
    seed: int = 0
    eval_seed: int = MAX_SEED
    final_window: int = 5
    device: str = "cpu"
    threads: str = "auto"  # auto or a count: peglab.threads
    name: str = "default"
    out_dir: str = "outputs"
    logger: Logger = Logger.none
    progress: ProgressMode = ProgressMode.auto
    restart: bool = False  # true: move a cell folder that holds another config aside and start the cell afresh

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
    if not 0 <= cfg.seed < MAX_SEED:
        _fail("seed", cfg.seed, f"must lie in [0, {MAX_SEED}) (seeds from {MAX_SEED} on are evaluation seeds)")
    if cfg.eval_seed < MAX_SEED:
        _fail("eval_seed", cfg.eval_seed, f"must be >= {MAX_SEED}, disjoint from every training seed")
    check_name(cfg.name)
    parse_threads(cfg.threads)
    check_device(cfg.device)
    return cfg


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
