"""The peg-touching task's `env` section (torch-free): the schema conf/env/peg.yaml fills in, and its checks."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from omegaconf import MISSING

from peglab.envs.registry import TaskConfig
from peglab.schema.checks import check_positive, check_range, fail, warn

# Choice keys are StrEnums: Hydra refuses a typo when it composes the config, naming the allowed values
ActionMode = StrEnum("ActionMode", ["absolute", "incremental"])
DuPenalty = StrEnum("DuPenalty", ["norm", "squared"])


@dataclass
class ShiftConfig:
    tau_rel: float = MISSING
    K_rel: float = MISSING
    K_sur_rel: float = MISSING
    K_sur_min: float = MISSING


@dataclass
class PegConfig(TaskConfig):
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


def validate(env: PegConfig) -> None:
    """The peg's own rules (the common ones, horizons and envs, are peglab.schema.validation's)."""
    for key in ("tau_x", "tau_z"):
        check_positive(f"env.{key}", getattr(env, key))
    if env.w_du < 0:
        fail("env.w_du", env.w_du, "must be >= 0")
    for key in ("tau_x", "tau_z"):
        if getattr(env, key) <= env.dt:
            fail(f"env.{key}", getattr(env, key), f"must exceed env.dt={env.dt} (Euler step of a first-order lag)")
    for key in ("K1_range", "K2_range", "K_sur_range", "x_d_range", "f_d_range", "x0_range", "z0_range",
                "u_x_clip", "u_z_clip"):
        check_range(f"env.{key}", getattr(env, key))
    if env.K_sur_range[0] <= 0:
        fail("env.K_sur_range", env.K_sur_range, "surface stiffness must be > 0")
    if env.f_d_range[1] >= 0:
        fail("env.f_d_range", env.f_d_range, "desired forces must be < 0 (compressive force is negative)")
    lo, hi = env.u_x_clip
    if env.x_d_range[0] < lo or env.x_d_range[1] > hi:
        fail("env.x_d_range", env.x_d_range, f"goals must lie inside the position box env.u_x_clip={env.u_x_clip} "
              "(the peg cannot settle outside it)")
    if env.x0_range[0] < lo or env.x0_range[1] > hi:
        warn("env.x0_range", f"{env.x0_range} starts pegs outside the position box env.u_x_clip={env.u_x_clip}")
    if env.z0_range[0] < env.u_z_clip[0] or env.z0_range[1] > env.u_z_clip[1]:
        warn("env.z0_range", f"{env.z0_range} starts pegs outside the height box env.u_z_clip={env.u_z_clip}")
    g_max = max(map(abs, env.K1_range)) + max(map(abs, env.K2_range))  # |g(x)| <= |K1| + |K2|
    deepest = env.K_sur_range[0] * (env.u_z_clip[0] - g_max)  # the softest surface, pressed as far as the box allows
    if env.f_d_range[0] < deepest:
        warn("env.f_d_range", f"{env.f_d_range} asks for forces below {deepest:.4g}, which the softest surface "
              f"(K_sur={env.K_sur_range[0]}) cannot give within env.u_z_clip={env.u_z_clip}")
    for key in ("tau_rel", "K_rel"):
        value = getattr(env.shift, key)
        if not 0 <= value < 1:
            fail(f"env.shift.{key}", value, "must lie in [0, 1) so the shifted parameter keeps its sign")
    if env.shift.K_sur_rel < 0:
        fail("env.shift.K_sur_rel", env.shift.K_sur_rel, "must be >= 0")
    if env.shift.K_sur_min >= env.K_sur_range[1] * (1 + env.shift.K_sur_rel):
        fail("env.shift.K_sur_min", env.shift.K_sur_min, "no shifted K_sur can exceed it")
