"""Batched peg-touching physics in pure torch (docs/protocol.md): one implementation for training and evaluation.

`PegSim` is the peg's `peglab.envs.batched.BatchedSim`: its draws (`sample_trajectories`), its initial state
and its step (`advance`), pure functions of [N] / [N, 2] tensors; `peglab.envs.env.TaskEnv` adapts it to
TorchRL, the evaluation rollout drives it directly.

Conventions (docs/protocol.md): f = K_sur min(z - g(x), 0) <= 0, e = [x_d - x, f_d - f], sigma_k = sigma_{k-1} + dt e_k
(includes the current error), u absolute position commands clipped by the plant, r_k = -(||e_{k+1}|| +
w_du ||u_k - u_{k-1}||) with u_{-1} = (x_0, z_0). The penalty uses the raw command the policy emitted.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from peglab.envs.batched import BatchedSim
from peglab.envs.peg.config import PegConfig

MAX_REJECTION_ROUNDS = 1000


def _uniform(n: int, lo_hi: list[float], gen: torch.Generator, device: torch.device) -> torch.Tensor:
    lo, hi = float(lo_hi[0]), float(lo_hi[1])
    return lo + (hi - lo) * torch.rand(n, generator=gen, device=device, dtype=torch.float32)


def sample_trajectories(cfg: PegConfig, n: int, gen: torch.Generator, distribution: str,
                        device: torch.device) -> dict[str, torch.Tensor]:
    """Draw parameters mu, goals and initial states for n trajectories (a dict of [n] tensors).

    `shifted` is the generalisation test's distribution [V-E-2]: a nominal mu from the training distribution, then
    tau_i (1 + U[-tau_rel, tau_rel]), K_j (1 + U[-K_rel, K_rel]), K_sur (1 + U[-K_sur_rel, K_sur_rel]), the K_sur
    shift redrawn until K_sur > K_sur_min.
    """
    if distribution not in ("train", "shifted"):
        raise ValueError(f"distribution {distribution!r} is invalid: allowed values are train, shifted")
    out = {
        "tau_x": torch.full((n,), cfg.tau_x, device=device),
        "tau_z": torch.full((n,), cfg.tau_z, device=device),
        "K1": _uniform(n, cfg.K1_range, gen, device),
        "K2": _uniform(n, cfg.K2_range, gen, device),
        "K_sur": _uniform(n, cfg.K_sur_range, gen, device),
    }
    if distribution == "shifted":
        s = cfg.shift
        for key, rel in (("tau_x", s.tau_rel), ("tau_z", s.tau_rel), ("K1", s.K_rel), ("K2", s.K_rel)):
            out[key] = out[key] * (1 + _uniform(n, [-rel, rel], gen, device))
        nominal = out["K_sur"]
        k_sur = nominal * (1 + _uniform(n, [-s.K_sur_rel, s.K_sur_rel], gen, device))
        for _ in range(MAX_REJECTION_ROUNDS):
            bad = k_sur <= s.K_sur_min
            if not bool(bad.any()):
                break
            redraw = nominal * (1 + _uniform(n, [-s.K_sur_rel, s.K_sur_rel], gen, device))
            k_sur = torch.where(bad, redraw, k_sur)
        else:
            raise ValueError(f"env.shift: no shifted K_sur above K_sur_min={s.K_sur_min} after "
                             f"{MAX_REJECTION_ROUNDS} redraws; widen env.K_sur_range or env.shift.K_sur_rel")
        out["K_sur"] = k_sur
    out["x_d"] = _uniform(n, cfg.x_d_range, gen, device)
    out["f_d"] = _uniform(n, cfg.f_d_range, gen, device)
    out["x0"] = _uniform(n, cfg.x0_range, gen, device)
    out["z0"] = _uniform(n, cfg.z0_range, gen, device)
    return out


def surface(x: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor) -> torch.Tensor:
    """g(x) = K1 sin x + K2 cos x."""
    return K1 * torch.sin(x) + K2 * torch.cos(x)


def surface_slope(x: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor) -> torch.Tensor:
    """g'(x) = K1 cos x - K2 sin x."""
    return K1 * torch.cos(x) - K2 * torch.sin(x)


def contact_force(x: torch.Tensor, z: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor,
                  K_sur: torch.Tensor) -> torch.Tensor:
    """f = K_sur min(z - g(x), 0): compressive force is negative."""
    return K_sur * torch.clamp(z - surface(x, K1, K2), max=0.0)


@dataclass
class SimState:
    """Everything that evolves in a trajectory (all [N] or [N, 2] tensors)."""

    x: torch.Tensor
    z: torch.Tensor
    error: torch.Tensor  # e_k, [N, 2]
    error_integral: torch.Tensor  # sigma_k, [N, 2]
    u_prev: torch.Tensor  # u_{k-1}, [N, 2]
    step: torch.Tensor  # k, [N] int64


def tracking_error(x: torch.Tensor, z: torch.Tensor, t: dict[str, torch.Tensor]) -> torch.Tensor:
    """e = [x_d - x, f_d - f] [N, 2] for trajectories `t` at positions x, z."""
    f = contact_force(x, z, t["K1"], t["K2"], t["K_sur"])
    return torch.stack([t["x_d"] - x, t["f_d"] - f], dim=-1)


@dataclass(frozen=True)
class Plant:
    """The constants of one step: dt, the command clip box, the du penalty (weight, form), the action mode."""

    dt: float
    u_lo: torch.Tensor  # [2]
    u_hi: torch.Tensor  # [2]
    w_du: float
    du_penalty: str
    action_mode: str


def advance(s: SimState, t: dict[str, torch.Tensor], u: torch.Tensor, p: Plant) -> tuple[SimState, torch.Tensor]:
    """One dt of every trajectory under commands u [N, 2]: the next state and the rewards r_k [N] (docs/protocol.md).

    A pure function of tensors (the evaluation rollout compiles it together with the policy:
    peglab.evaluation.rollout)."""
    y = torch.stack([s.x, s.z], dim=-1)
    command = u if p.action_mode == "absolute" else y + u
    command = torch.maximum(torch.minimum(command, p.u_hi), p.u_lo)
    rate = p.dt / torch.stack([t["tau_x"], t["tau_z"]], dim=-1)
    y_next = y + rate * (command - y)
    x, z = y_next.unbind(-1)
    error = tracking_error(x, z, t)
    du = u - s.u_prev
    du_cost = du.pow(2).sum(-1) if p.du_penalty == "squared" else torch.linalg.vector_norm(du, dim=-1)
    reward = -(torch.linalg.vector_norm(error, dim=-1) + p.w_du * du_cost)
    return SimState(x=x, z=z, error=error, error_integral=s.error_integral + p.dt * error, u_prev=u,
                    step=s.step + 1), reward


class PegSim(BatchedSim):
    """N peg-touching trajectories advanced together (peglab.envs.batched: seeds, resets, checkpoints)."""

    state_class = SimState

    @staticmethod
    def make_plant(cfg: PegConfig, device: torch.device, dtype: torch.dtype = torch.float32) -> Plant:
        return Plant(float(cfg.dt), torch.tensor([cfg.u_x_clip[0], cfg.u_z_clip[0]], dtype=dtype, device=device),
                     torch.tensor([cfg.u_x_clip[1], cfg.u_z_clip[1]], dtype=dtype, device=device), cfg.w_du,
                     cfg.du_penalty, cfg.action_mode)

    sample = staticmethod(sample_trajectories)
    advance = staticmethod(advance)

    @staticmethod
    def initial(t: dict[str, torch.Tensor], n: int, dt: float, device: torch.device) -> SimState:
        # x and z as views of one [N, 2] tensor, strided as `advance` returns them: a compiled rollout
        # (peglab.evaluation.rollout) then builds one graph, not a second for the state's new strides after the first
        # step
        x, z = torch.stack([t["x0"], t["z0"]], dim=-1).unbind(-1)
        error = tracking_error(x, z, t)
        return SimState(x=x, z=z, error=error, error_integral=dt * error, u_prev=torch.stack([x, z], dim=-1),
                        step=torch.zeros(n, dtype=torch.long, device=device))

    @staticmethod
    def outputs(s: SimState) -> torch.Tensor:
        return torch.stack([s.x, s.z], dim=-1)

    # the loop state xi = (x, z, sigma_x,k-1, sigma_f,k-1): the audit's (peglab.stability)
    loop_dims = 2

    @staticmethod
    def loop_plant(s: SimState) -> torch.Tensor:
        return torch.stack([s.x, s.z], -1)

    @staticmethod
    def error_of(y: torch.Tensor, t: dict[str, torch.Tensor]) -> torch.Tensor:
        return tracking_error(y[..., 0], y[..., 1], t)

    @staticmethod
    def at(y: torch.Tensor, error: torch.Tensor, sigma: torch.Tensor, u_prev: torch.Tensor) -> SimState:
        return SimState(x=y[..., 0], z=y[..., 1], error=error, error_integral=sigma, u_prev=u_prev,
                        step=torch.zeros(y.shape[:-1], dtype=torch.long, device=y.device))

    @staticmethod
    def goal(t: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """x = x_d, in contact with force f_d; the absolute command that holds a position is that position."""
        y = torch.stack([t["x_d"], surface(t["x_d"], t["K1"], t["K2"]) + t["f_d"] / t["K_sur"]], -1)
        return y, y

    @staticmethod
    def clip(u: torch.Tensor, p: Plant) -> torch.Tensor:
        return torch.maximum(torch.minimum(u, p.u_hi), p.u_lo)

    @staticmethod
    def passes(u: torch.Tensor, p: Plant) -> torch.Tensor:
        return (u > p.u_lo) & (u < p.u_hi)

    @staticmethod
    def rates(t: dict[str, torch.Tensor], p: Plant) -> torch.Tensor:
        """dt / tau per channel: the residual then reads as the commanded position's gap."""
        return p.dt / torch.stack([t["tau_x"], t["tau_z"]], -1)

    @staticmethod
    def commanded(u: torch.Tensor, t: dict[str, torch.Tensor]) -> torch.Tensor:
        return u  # a lag settles where it is commanded
