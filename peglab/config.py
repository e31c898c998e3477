"""Typed run configuration: the schema every composed config is checked against.

Types live here, values and their one-line comments live in `conf/*.yaml`, once. Hydra composes the YAML onto
`RunConfig` (so a typo'd key or a wrong type fails at composition); `validate()` then checks the cross-field rules
and raises a `ValueError` naming the key, the value and what is allowed, before any work starts. Nothing below this
module imports Hydra: code takes a `RunConfig` (or one of its parts) and explicit paths.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import torch

from peglab.threads import parse as parse_threads

ACTION_MODES = ("absolute", "incremental")
DU_PENALTIES = ("norm", "squared")
LOGGERS = ("none", "csv", "tensorboard", "wandb")
PROGRESS = ("auto", "bar", "log", "none")
DISTRIBUTIONS = ("train", "shifted")
JOBS = ("cell", "landscape", "generalize")
ALGOS = ("ppo", "ppo_tc", "cppo", "cppo_robust", "pi")
CONSTRAINED_ALGOS = ("cppo", "cppo_robust")
ACTIVATIONS = ("tanh",)
INITS = ("orthogonal", "torch_default")  # net.init: baselines PPO2's ortho_init, or PyTorch's nn.Linear default
MAX_SEED = 10**9  # training generators use seeds below this; evaluation generators use seeds at or above it


@dataclass
class ShiftConfig:
    tau_rel: float = 0.5
    K_rel: float = 0.5
    K_sur_rel: float = 1.0
    K_sur_min: float = 1.0


@dataclass
class EnvConfig:
    name: str = "peg"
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
    du_penalty: str = "norm"
    action_mode: str = "absolute"
    train_horizon: int = 4000
    test_horizon: int = 8000
    num_envs: int = 16
    shift: ShiftConfig = field(default_factory=ShiftConfig)


@dataclass
class ConstraintConfig:
    """C-PPO's constrained actor (design §6): per channel u_c = b_c + H_c(e_c + lam_c sigma_c), h_lo <= H_c' <= h_hi."""

    certify_for: str = "train"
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
    name: str = "ppo_tc"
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
    activation: str = "tanh"
    init: str = "orthogonal"  # the unconstrained networks' initialisation (policy.init_mlp)


@dataclass
class ScaleConfig:
    name: str = "tiny"
    episodes: int = 64
    checkpoint_marks: list[int] = field(default_factory=lambda: [32, 64])
    eval_marks: list[int] = field(default_factory=lambda: [64])
    eval_trajectories: int = 64
    eval_distributions: list[str] = field(default_factory=lambda: ["train"])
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
    distributions: list[str] = field(default_factory=lambda: ["train", "shifted"])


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
    job: str = "cell"
    seed: int = 0
    eval_seed: int = MAX_SEED
    final_window: int = 5
    device: str = "cpu"
    threads: str = "auto"  # auto or a count: peglab.threads
    name: str = "default"
    out_dir: str = "outputs"
    logger: str = "none"
    progress: str = "auto"
    restart: bool = False  # true: move a cell folder that holds another config aside and start the cell afresh

    @property
    def steps_per_env(self) -> int:
        """Steps each of the `num_envs` parallel envs runs per collected batch."""
        return self.algo.frames_per_batch // self.env.num_envs


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ValueError(f"config key '{key}' = {value!r} is invalid: {allowed}")


def _check_choice(key: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        _fail(key, value, "allowed values are " + ", ".join(allowed))


def _check_positive(key: str, value: float) -> None:
    if not value > 0:
        _fail(key, value, "must be > 0")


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


def resolve_device(device: str) -> torch.device:
    """The torch device named by `device`, or a ValueError saying what is allowed here."""
    allowed = "cpu, cuda or cuda:N (cuda only where torch sees a CUDA device)"
    try:
        dev = torch.device(device)
    except RuntimeError:
        _fail("device", device, allowed)
    if dev.type not in ("cpu", "cuda"):
        _fail("device", device, allowed)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            _fail("device", device, "this machine has no CUDA device torch can use; use device=cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            _fail("device", device, f"this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev


def validate(cfg: RunConfig) -> RunConfig:
    """Check the cross-field rules of a composed config; return it unchanged or raise ValueError."""
    env, algo, net, scale = cfg.env, cfg.algo, cfg.net, cfg.scale
    for key in ("dt", "tau_x", "tau_z", "w_du"):
        value = getattr(env, key)
        if key == "w_du":
            if value < 0:
                _fail("env.w_du", value, "must be >= 0")
        else:
            _check_positive(f"env.{key}", value)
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
    _check_choice("env.du_penalty", env.du_penalty, DU_PENALTIES)
    _check_choice("env.action_mode", env.action_mode, ACTION_MODES)
    for key in ("train_horizon", "test_horizon", "num_envs"):
        _check_positive(f"env.{key}", getattr(env, key))
    if env.test_horizon < cfg.final_window:
        _fail("env.test_horizon", env.test_horizon, f"must be >= final_window={cfg.final_window}")
    _check_positive("final_window", cfg.final_window)
    for key in ("tau_rel", "K_rel"):
        value = getattr(env.shift, key)
        if not 0 <= value < 1:
            _fail(f"env.shift.{key}", value, "must lie in [0, 1) so the shifted parameter keeps its sign")
    if env.shift.K_sur_rel < 0:
        _fail("env.shift.K_sur_rel", env.shift.K_sur_rel, "must be >= 0")
    if env.shift.K_sur_min >= env.K_sur_range[1] * (1 + env.shift.K_sur_rel):
        _fail("env.shift.K_sur_min", env.shift.K_sur_min, "no shifted K_sur can exceed it")

    _check_choice("algo.name", algo.name, ALGOS)
    for key in ("frames_per_batch", "num_epochs", "num_minibatches", "lr", "adam_eps", "clip_epsilon",
                "max_grad_norm"):
        _check_positive(f"algo.{key}", getattr(algo, key))
    for key in ("vf_coef", "entropy_coeff"):
        if getattr(algo, key) < 0:
            _fail(f"algo.{key}", getattr(algo, key), "must be >= 0")
    for key in ("gamma", "lmbda"):
        if not 0 <= getattr(algo, key) <= 1:
            _fail(f"algo.{key}", getattr(algo, key), "must lie in [0, 1]")
    if algo.frames_per_batch % env.num_envs:
        _fail("algo.frames_per_batch", algo.frames_per_batch,
              f"must be a multiple of env.num_envs={env.num_envs} (each env runs the same number of steps)")
    if algo.frames_per_batch % algo.num_minibatches:
        _fail("algo.num_minibatches", algo.num_minibatches,
              f"must divide algo.frames_per_batch={algo.frames_per_batch} into equal minibatches")

    if algo.name in CONSTRAINED_ALGOS:
        if algo.constraint is None:
            _fail("algo.constraint", None, f"algo={algo.name} needs its constraint section (see conf/algo/cppo.yaml)")
        if not algo.integral_input:
            _fail("algo.integral_input", False, f"algo={algo.name} reads [e, sigma]: must be true")
        if env.action_mode != "absolute":
            _fail("env.action_mode", env.action_mode, f"algo={algo.name} is certified for absolute commands only")
        for key in ("theta", "h_lo", "in_scale", "bias"):
            if len(getattr(algo.constraint, key)) != 2:
                _fail(f"algo.constraint.{key}", getattr(algo.constraint, key), "must give one value per channel (x, f)")
        for key in ("init_std", "alpha0"):
            _check_positive(f"algo.constraint.{key}", getattr(algo.constraint, key))
        if not algo.constraint.alpha0 < 1:
            _fail("algo.constraint.alpha0", algo.constraint.alpha0, "must lie in (0, 1)")
        from peglab.stability.bounds import certified_bounds

        certified_bounds(env, algo.constraint)  # raises if the bounds leave the certified region
    if algo.name == "pi":
        if algo.pi is None:
            _fail("algo.pi", None, "algo=pi needs its gains (see conf/algo/pi.yaml)")
        for key in ("kp", "ki", "bias"):
            if len(getattr(algo.pi, key)) != 2:
                _fail(f"algo.pi.{key}", getattr(algo.pi, key), "must give one value per channel (x, f)")
        if not algo.integral_input:
            _fail("algo.integral_input", False, "algo=pi reads [e, sigma]: must be true")

    for key in ("actor", "critic", "depth"):
        _check_positive(f"net.{key}", getattr(net, key))
    _check_choice("net.activation", net.activation, ACTIVATIONS)
    _check_choice("net.init", net.init, INITS)

    _check_positive("scale.episodes", scale.episodes)
    _check_positive("scale.eval_trajectories", scale.eval_trajectories)
    _check_marks("scale.checkpoint_marks", scale.checkpoint_marks, scale.episodes)
    _check_marks("scale.eval_marks", scale.eval_marks, scale.episodes)
    for dist in scale.eval_distributions:
        _check_choice("scale.eval_distributions", dist, DISTRIBUTIONS)
    if not scale.seeds or len(set(scale.seeds)) != len(scale.seeds):
        _fail("scale.seeds", scale.seeds, "must be a non-empty list of distinct seeds")
    for s in scale.seeds:
        if not 0 <= s < MAX_SEED:
            _fail("scale.seeds", scale.seeds, f"every seed must lie in [0, {MAX_SEED})")
    if cfg.job == "generalize" and scale.generalization_episode not in scale.checkpoint_marks:
        _fail("scale.generalization_episode", scale.generalization_episode,
              f"must be one of scale.checkpoint_marks={list(scale.checkpoint_marks)} (its checkpoint is evaluated)")
    if scale.failure_window == 1 or scale.failure_window < 0:
        _fail("scale.failure_window", scale.failure_window,
              "must be 0 (no failure classes) or >= 2 steps (a longer window than the test horizon takes it all)")

    au = cfg.audit
    for key in ("samples", "newton_iters", "newton_tol", "cert_rtol"):
        _check_positive(f"audit.{key}", getattr(au, key))
    if not 0 <= au.contact_fraction <= 1:
        _fail("audit.contact_fraction", au.contact_fraction, "must lie in [0, 1]")
    if au.x_spread < 0:
        _fail("audit.x_spread", au.x_spread, "must be >= 0")
    if au.force_min >= 0:
        _fail("audit.force_min", au.force_min, "must be < 0 (contact forces are negative)")
    if len(au.sigma_spread) != 2 or min(au.sigma_spread) < 0:
        _fail("audit.sigma_spread", au.sigma_spread, "must be two non-negative spreads (x, f)")
    for dist in au.distributions:
        _check_choice("audit.distributions", dist, DISTRIBUTIONS)

    _check_choice("job", cfg.job, JOBS)
    la = cfg.landscape
    for key in ("p_range", "q_range"):
        _check_range(f"landscape.{key}", getattr(la, key))
    for key in ("n_p", "n_q", "trajectories"):
        _check_positive(f"landscape.{key}", getattr(la, key))
    if cfg.job == "landscape" and algo.name != "pi":
        _fail("algo", algo.name, "job=landscape sweeps the PI controller's force gains: use algo=pi")

    if not 0 <= cfg.seed < MAX_SEED:
        _fail("seed", cfg.seed, f"must lie in [0, {MAX_SEED}) (seeds from {MAX_SEED} on are evaluation seeds)")
    if cfg.eval_seed < MAX_SEED:
        _fail("eval_seed", cfg.eval_seed, f"must be >= {MAX_SEED}, disjoint from every training seed")
    parse_threads(cfg.threads)
    _check_choice("logger", cfg.logger, LOGGERS)
    _check_choice("progress", cfg.progress, PROGRESS)
    resolve_device(cfg.device)
    return cfg


def to_dict(cfg: RunConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def from_dict(data: dict[str, Any]) -> RunConfig:
    """A RunConfig from a plain dict (a cell's config.yaml), type-checked against the schema and validated."""
    from omegaconf import OmegaConf

    return validate(OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RunConfig), data)))
