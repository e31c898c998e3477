"""The motor task's `env` section (torch-free): the schema conf/env/motor.yaml fills in, and its checks."""

from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import MISSING

from peglab.envs.registry import TaskConfig
from peglab.schema.checks import check_positive, check_range, fail


@dataclass
class MotorShift:
    J_rel: float = MISSING
    b_rel: float = MISSING
    tau_rel: float = MISSING


@dataclass
class MotorConfig(TaskConfig):
    dt: float = MISSING
    J_range: list[float] = MISSING
    b: float = MISSING
    tau_m: float = MISSING
    T_L_range: list[float] = MISSING
    theta_d_range: list[float] = MISSING
    theta0_range: list[float] = MISSING
    u_clip: list[float] = MISSING
    w_du: float = MISSING
    train_horizon: int = MISSING
    test_horizon: int = MISSING
    num_envs: int = MISSING
    shift: MotorShift = field(default_factory=MotorShift)


def validate(env: MotorConfig) -> None:
    """The motor's own rules (the common ones, horizons and envs, are peglab.schema.validation's)."""
    for key in ("b", "tau_m"):
        check_positive(f"env.{key}", getattr(env, key))
    if env.w_du < 0:
        fail("env.w_du", env.w_du, "must be >= 0")
    for key in ("J_range", "T_L_range", "theta_d_range", "theta0_range", "u_clip"):
        check_range(f"env.{key}", getattr(env, key))
    if env.J_range[0] <= 0:
        fail("env.J_range", env.J_range, "inertias must be > 0")
    if env.u_clip[0] >= 0 or env.u_clip[1] <= 0:
        fail("env.u_clip", env.u_clip, "the torque box must hold zero (a motor at rest)")
    if max(map(abs, env.T_L_range)) >= min(-env.u_clip[0], env.u_clip[1]):
        fail("env.T_L_range", env.T_L_range, f"every load torque must be inside the torque box env.u_clip="
             f"{env.u_clip}, or no command holds the goal")
    for key in ("J_rel", "b_rel", "tau_rel"):
        value = getattr(env.shift, key)
        if not 0 <= value < 1:
            fail(f"env.shift.{key}", value, "must lie in [0, 1) so the shifted parameter stays positive")
