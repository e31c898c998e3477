"""The closed loop as a map F on the loop state xi = (y, sigma_k-1) of any task (peglab.envs.batched), its
Jacobian by autograd, and damped Newton on F(xi) = xi: what the equilibrium search (equilibrium.py) is made of."""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.func import jacrev

from peglab.envs import TaskConfig, task
from peglab.stability.jacobian import closed_loop_step

HOLD = "sigma_hold"  # the held integral state, beside the trajectories' parameters


def plant_of(env: TaskConfig, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"):
    """The step's constants for `env` in `dtype` (the solver works in float64)."""
    return task(env.name).simulator().make_plant(env, torch.device(device), dtype)


def as_float64(policy: nn.Module) -> nn.Module:
    """A float64 copy of a mean-action module (the original, and its training, stay as they are), its weights
    fixed (no gradient: the solver differentiates with respect to the state only)."""
    copied = copy.deepcopy(policy).double()
    for p in copied.parameters():
        p.requires_grad_(False)
    return copied


class ClosedLoop:
    """F(xi) for N trajectories of `traj` ([N] tensors) of the task simulated by `sim`: one step of policy +
    physics on the loop state xi = (y, sigma_k-1) (peglab.envs.batched: y the plant's `loop_dims` values).

    `hold` [N, channels]: the policy reads this integral state whatever the error (the loop state is y): the fast
    part of a loop whose integral winds up, at one value of it."""

    def __init__(self, sim: type, policy: nn.Module, integral_input: bool, traj: dict[str, torch.Tensor], plant,
                 hold: torch.Tensor | None = None):
        self.sim, self.policy, self.integral_input, self.plant = sim, policy, integral_input, plant
        self.traj = dict(traj) if hold is None else {**traj, HOLD: hold}
        self.d = sim.loop_dims
        self.c = sim.error_of(sim.goal(traj)[0], traj).shape[-1]  # the error's channels
        self.dim = self.d + self.c if integral_input and hold is None else self.d
        self.keys = sorted(self.traj)
        self._jac = torch.vmap(jacrev(self._one))

    def _one(self, xi: torch.Tensor, *values: torch.Tensor) -> torch.Tensor:
        t = dict(zip(self.keys, values, strict=True))
        sim = self.sim
        if HOLD in t:  # the policy at the held integral state; the physics as ever
            e = sim.error_of(xi, t)
            u = self.policy(e[None], t[HOLD][None])[0]
            nxt, _ = sim.advance(sim.at(xi, e, t[HOLD], u), t, u, self.plant)
            return sim.loop_plant(nxt)
        full = xi if self.dim > self.d else torch.cat([xi, xi.new_zeros(self.c)])
        return closed_loop_step(sim, self.policy, self.integral_input, full, t, self.plant)[:self.dim]

    def _values(self, rows: torch.Tensor) -> list[torch.Tensor]:
        return [self.traj[k][rows] for k in self.keys]

    def step(self, xi: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """F(xi) [n, d] for the trajectories `rows` (indices into traj): the step of `_one` on the whole batch at
        once (the policy and `advance` are batched; vmap is for the Jacobian)."""
        t = {k: v[rows] for k, v in self.traj.items()}
        sim, y = self.sim, xi[:, :self.d]
        e = sim.error_of(y, t)
        if HOLD in t:
            sigma = t[HOLD]
        elif self.dim > self.d:
            sigma = xi[:, self.d:] + self.plant.dt * e
        else:
            sigma = torch.zeros_like(e)
        u = self.policy(e, sigma) if self.integral_input else self.policy(e)
        nxt, _ = sim.advance(sim.at(y, e, sigma, u), t, u, self.plant)
        y = sim.loop_plant(nxt)
        return torch.cat([y, sigma], -1) if self.dim > self.d else y

    def jacobian(self, xi: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """dF/dxi [n, d, d] by autograd: the rows are independent, so d(sum_n F_n,i)/d xi_n is row i of each
        J_n, one backward pass of the batched step per output (d of them; `jacobian_vmap` is the same by
        jacrev under vmap, slower here: docs/performance.md)."""
        if not len(rows):
            return xi.new_zeros(0, self.dim, self.dim)
        with torch.enable_grad():
            x1 = xi.detach().requires_grad_(True)
            out = self.step(x1, rows)
            grads = [torch.autograd.grad(out[:, i].sum(), x1, retain_graph=i < self.dim - 1)[0]
                     for i in range(self.dim)]
        return torch.stack(grads, -2)

    def jacobian_vmap(self, xi: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """dF/dxi [n, d, d] by jacrev of the one-trajectory step under vmap (the oracle of `jacobian`)."""
        return self._jac(xi, *self._values(rows)) if len(rows) else xi.new_zeros(0, self.dim, self.dim)

    def scaled_residual(self, xi: torch.Tensor, Fxi: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """(F(xi) - xi) in natural units: y's by the task's `rates` (the peg's: the commanded position's gap,
        divided by dt / tau) and, with the integral state, the error (divided by dt), so one tolerance reads the
        same in every row."""
        rate = self.sim.rates({k: v[rows] for k, v in self.traj.items()}, self.plant)
        scale = rate if self.dim == self.d else torch.cat([rate, rate.new_full((len(rate), self.c), self.plant.dt)], -1)
        return (Fxi - xi) / scale


class TwoSteps(ClosedLoop):
    """F(F(xi)): its fixed points away from F's are the period-2 cycles."""

    def step(self, xi: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return super().step(super().step(xi, rows), rows)


def newton(loop: ClosedLoop, xi: torch.Tensor, iters: int, tol: float, halvings: int = 12
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Damped Newton on F(xi) = xi per row from xi [N, d]; returns (xi, converged). A step is halved until the
    scaled residual falls; a row whose residual cannot fall leaves the iteration unconverged."""
    n = xi.shape[0]
    rows_all = torch.arange(n, device=xi.device)
    xi = xi.clone()
    R = loop.scaled_residual(xi, loop.step(xi, rows_all), rows_all).norm(dim=-1)
    active = rows_all[R > tol]
    eye = torch.eye(loop.dim, dtype=xi.dtype, device=xi.device)
    for _ in range(iters):
        if active.numel() == 0:
            break
        xa = xi[active]
        G = loop.step(xa, active) - xa
        step = -(torch.linalg.pinv(loop.jacobian(xa, active) - eye) @ G.unsqueeze(-1)).squeeze(-1)
        done = torch.zeros(len(active), dtype=torch.bool, device=xi.device)
        t = 1.0
        for _ in range(halvings):
            pend = torch.nonzero(~done).squeeze(-1)
            cand = xa[pend] + t * step[pend]
            rc = loop.scaled_residual(cand, loop.step(cand, active[pend]), active[pend]).norm(dim=-1)
            ok = rc < R[active[pend]]
            xi[active[pend[ok]]] = cand[ok]
            R[active[pend[ok]]] = rc[ok]
            done[pend[ok]] = True
            if bool(done.all()):
                break
            t /= 2
        active = active[done & (R[active] > tol)]
    return xi, R <= tol
