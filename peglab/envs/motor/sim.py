"""The motor's physics in pure torch: its draws, its initial state and its step (peglab.envs.batched.BatchedSim).

Per step of dt (tensors [N], or [N, 1] for the error, its integral and the command):

    torque_k+1 = torque_k + a (clip(u_k) - torque_k),             a = 1 - exp(-dt / tau_m)
    omega_k+1  = omega_k + g (torque_k+1 - b omega_k - T_L),      g = (1 - exp(-b dt / J)) / b
    theta_k+1  = theta_k + dt omega_k+1
    e_k+1 = theta_d - theta_k+1,   sigma_k+1 = sigma_k + dt e_k+1
    r_k = -(|e_k+1| + w_du |u_k - u_k-1|),  u_-1 = 0 (the motor starts at rest, no torque)

The lag and the friction are stepped exactly for an input held over the step (a and g are the exact solutions of
tau_m torque' = u - torque and J omega' = torque - b omega - T_L; as dt -> 0 they are Euler's dt / tau_m and dt / J),
the angle semi-implicitly. At dt = 0.01 Euler's 1 - b dt / J would leave the lightest shifted loads (J = 0.005,
b = 1.5: -2) unstable with no command at all, an artefact of the step, not of the plant; the exact factor
exp(-b dt / J) is in (0, 1) at every draw. docs/tasks.md says why dt = 0.01.
The penalty uses the raw command the policy emitted, as the peg's.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from peglab.envs.batched import BatchedSim
from peglab.envs.motor.config import MotorConfig


@dataclass
class MotorState:
    theta: torch.Tensor
    omega: torch.Tensor
    torque: torch.Tensor  # the actuator's output, lagging the clipped command
    error: torch.Tensor  # e_k, [N, 1]
    error_integral: torch.Tensor  # sigma_k, [N, 1]
    u_prev: torch.Tensor  # u_k-1, [N, 1]
    step: torch.Tensor  # k, [N] int64


@dataclass(frozen=True)
class MotorPlant:
    dt: float
    u_lo: float
    u_hi: float
    w_du: float


def _uniform(n: int, lo_hi: list[float], gen: torch.Generator, device: torch.device) -> torch.Tensor:
    lo, hi = float(lo_hi[0]), float(lo_hi[1])
    return lo + (hi - lo) * torch.rand(n, generator=gen, device=device, dtype=torch.float32)


def sample(cfg: MotorConfig, n: int, gen: torch.Generator, distribution: str, device: torch.device
           ) -> dict[str, torch.Tensor]:
    """Parameters, goals and initial states of n trajectories. `shifted`: a nominal draw from the training
    distribution, then J (1 + U[-J_rel, J_rel]), b (1 + U[-b_rel, b_rel]), tau_m (1 + U[-tau_rel, tau_rel])."""
    if distribution not in ("train", "shifted"):
        raise ValueError(f"distribution {distribution!r} is invalid: allowed values are train, shifted")
    out = {"J": _uniform(n, cfg.J_range, gen, device), "b": torch.full((n,), cfg.b, device=device),
           "tau_m": torch.full((n,), cfg.tau_m, device=device), "T_L": _uniform(n, cfg.T_L_range, gen, device)}
    if distribution == "shifted":
        s = cfg.shift
        for key, rel in (("J", s.J_rel), ("b", s.b_rel), ("tau_m", s.tau_rel)):
            out[key] = out[key] * (1 + _uniform(n, [-rel, rel], gen, device))
    out["theta_d"] = _uniform(n, cfg.theta_d_range, gen, device)
    out["theta0"] = _uniform(n, cfg.theta0_range, gen, device)
    return out


def lag_gain(t: dict[str, torch.Tensor], dt: float) -> torch.Tensor:
    """a = 1 - exp(-dt / tau_m): the share of the command's gap the torque closes in one step."""
    return -torch.expm1(-dt / t["tau_m"])


def inertia_gain(t: dict[str, torch.Tensor], dt: float) -> torch.Tensor:
    """g = (1 - exp(-b dt / J)) / b: the speed one step adds per unit of net torque."""
    return -torch.expm1(-dt * t["b"] / t["J"]) / t["b"]


def advance(s: MotorState, t: dict[str, torch.Tensor], u: torch.Tensor, p: MotorPlant
            ) -> tuple[MotorState, torch.Tensor]:
    """One dt of every trajectory under torque commands u [N, 1]: the next state and the rewards [N]."""
    command = u[..., 0].clamp(p.u_lo, p.u_hi)
    torque = s.torque + lag_gain(t, p.dt) * (command - s.torque)
    omega = s.omega + inertia_gain(t, p.dt) * (torque - t["b"] * s.omega - t["T_L"])
    theta = s.theta + p.dt * omega
    error = (t["theta_d"] - theta).unsqueeze(-1)
    reward = -(error[..., 0].abs() + p.w_du * (u - s.u_prev)[..., 0].abs())
    return MotorState(theta=theta, omega=omega, torque=torque, error=error,
                      error_integral=s.error_integral + p.dt * error, u_prev=u, step=s.step + 1), reward


class MotorSim(BatchedSim):
    """N motor trajectories advanced together (peglab.envs.batched: seeds, resets, checkpoints)."""

    state_class = MotorState
    sample = staticmethod(sample)
    advance = staticmethod(advance)

    @staticmethod
    def make_plant(cfg: MotorConfig, device: torch.device, dtype: torch.dtype = torch.float32) -> MotorPlant:
        return MotorPlant(float(cfg.dt), float(cfg.u_clip[0]), float(cfg.u_clip[1]), float(cfg.w_du))

    @staticmethod
    def initial(t: dict[str, torch.Tensor], n: int, dt: float, device: torch.device) -> MotorState:
        theta = t["theta0"].clone()
        error = (t["theta_d"] - theta).unsqueeze(-1)
        zeros = torch.zeros(n, device=device)
        return MotorState(theta=theta, omega=zeros, torque=zeros.clone(), error=error, error_integral=dt * error,
                          u_prev=torch.zeros(n, 1, device=device), step=torch.zeros(n, dtype=torch.long, device=device))

    @staticmethod
    def outputs(s: MotorState) -> torch.Tensor:
        return s.theta.unsqueeze(-1)

    # the loop state xi = (theta, omega, torque, sigma_k-1): the audit's (peglab.stability)
    loop_dims = 3

    @staticmethod
    def loop_plant(s: MotorState) -> torch.Tensor:
        return torch.stack([s.theta, s.omega, s.torque], -1)

    @staticmethod
    def error_of(y: torch.Tensor, t: dict[str, torch.Tensor]) -> torch.Tensor:
        return (t["theta_d"] - y[..., 0]).unsqueeze(-1)

    @staticmethod
    def at(y: torch.Tensor, error: torch.Tensor, sigma: torch.Tensor, u_prev: torch.Tensor) -> MotorState:
        return MotorState(theta=y[..., 0], omega=y[..., 1], torque=y[..., 2], error=error, error_integral=sigma,
                          u_prev=u_prev, step=torch.zeros(y.shape[:-1], dtype=torch.long, device=y.device))

    @staticmethod
    def goal(t: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """At rest at theta_d with the actuator holding the load: torque = u = T_L."""
        y = torch.stack([t["theta_d"], torch.zeros_like(t["theta_d"]), t["T_L"]], -1)
        return y, t["T_L"].unsqueeze(-1)

    @staticmethod
    def clip(u: torch.Tensor, p: MotorPlant) -> torch.Tensor:
        return u.clamp(p.u_lo, p.u_hi)

    @staticmethod
    def passes(u: torch.Tensor, p: MotorPlant) -> torch.Tensor:
        return (u > p.u_lo) & (u < p.u_hi)

    @staticmethod
    def rates(t: dict[str, torch.Tensor], p: MotorPlant) -> torch.Tensor:
        """theta moves dt per unit of speed, omega g per unit of net torque, the torque a per unit of the command's
        gap (`inertia_gain`, `lag_gain`)."""
        return torch.stack([torch.full_like(t["J"], p.dt), inertia_gain(t, p.dt), lag_gain(t, p.dt)], -1)
