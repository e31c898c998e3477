"""The exact discrete closed-loop Jacobian for any policy: any task's by autograd, the peg's also by hand.

For the peg (docs/protocol.md), state xi_k = (x_k, z_k, sigma_x,k-1, sigma_f,k-1). With Pi_e = dpi/de and
Pi_s = dpi/dsigma (2x2 each) at s_k, A = diag(a_x, a_z) and E = de_k/d(x_k, z_k) = [[-1, 0], [kappa g'(x_k), -kappa]]:

    J = [[I - A + A (Pi_e + dt Pi_s) E,  A Pi_s],      (incremental commands: drop the "- A")
         [dt E,                          I     ]]

`closed_loop_jacobian` is that formula (the peg's, derived by hand: the tests' oracle); `autograd_closed_loop_jacobian`
(what the audit uses) is the same derivative taken by autograd through `closed_loop_step`, the policy composed with
`peglab.envs.peg.sim.advance`, so any differentiable step has one. tests/test_stability.py holds each to the other on
random states of both distributions.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.func import jacrev, vmap


def error_jacobian(kappa: torch.Tensor, g_prime: torch.Tensor) -> torch.Tensor:
    """E = de/d(x, z) for contact stiffness kappa (K_sur in contact, 0 in free space) and surface slope g'(x)."""
    zeros = torch.zeros_like(kappa)
    return torch.stack([torch.stack([-torch.ones_like(kappa), zeros], -1),
                        torch.stack([kappa * g_prime, -kappa], -1)], -2)


def closed_loop_jacobian(Pe: torch.Tensor, Ps: torch.Tensor, kappa: torch.Tensor, g_prime: torch.Tensor,
                         a_x: torch.Tensor, a_z: torch.Tensor, dt: float, action_mode: str = "absolute"
                         ) -> torch.Tensor:
    """J [N, 4, 4] from Pe, Ps [N, 2, 2] and per-sample kappa, g'(x), a_x, a_z [N]."""
    N = Pe.shape[0]
    eye = torch.eye(2, dtype=Pe.dtype, device=Pe.device).expand(N, 2, 2)
    A = torch.diag_embed(torch.stack([a_x, a_z], -1).to(Pe.dtype))
    E = error_jacobian(kappa.to(Pe.dtype), g_prime.to(Pe.dtype))
    top_left = A @ (Pe + dt * Ps) @ E + (eye - A if action_mode == "absolute" else eye)
    top = torch.cat([top_left, A @ Ps], -1)
    bottom = torch.cat([dt * E, eye], -1)
    return torch.cat([top, bottom], -2)


def spectral_radius(J: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(rho(J), the eigenvalue of largest modulus) for a batch of square matrices."""
    eig = torch.linalg.eigvals(J)
    idx = eig.abs().argmax(-1, keepdim=True)
    lead = eig.gather(-1, idx).squeeze(-1)
    return lead.abs(), lead


def closed_loop_step(sim: type, policy: Callable[..., torch.Tensor], integral_input: bool, xi: torch.Tensor,
                     traj: dict[str, torch.Tensor], plant) -> torch.Tensor:
    """One step of the closed loop of a task's simulator `sim` (peglab.envs.batched.BatchedSim) on one
    trajectory's state xi = (y, sigma_k-1) [d + channels]: the error and its integral sigma_k, the policy's command
    at (e_k, sigma_k), the physics; returns xi_{k+1}. `traj` holds that trajectory's parameters and goal (0-dim
    tensors)."""
    y, sigma_prev = xi[:sim.loop_dims], xi[sim.loop_dims:]
    e = sim.error_of(y, traj)
    sigma = sigma_prev + plant.dt * e
    u = (policy(e[None], sigma[None]) if integral_input else policy(e[None]))[0]
    nxt, _ = sim.advance(sim.at(y, e, sigma, u), traj, u, plant)
    return torch.cat([sim.loop_plant(nxt), sigma])


def autograd_closed_loop_jacobian(sim: type, policy: Callable[..., torch.Tensor], integral_input: bool,
                                  xi: torch.Tensor, traj: dict[str, torch.Tensor], plant, chunk: int = 8192
                                  ) -> torch.Tensor:
    """J [N, D, D] = d xi_{k+1} / d xi_k at states xi [N, D] of trajectories `traj` ([N] tensors), by autograd
    (`jacrev` of `closed_loop_step` under `vmap`). A clipped command and free space come out flat, as the clip and
    the peg's contact force's min are."""
    keys = sorted(traj)

    def one(x1: torch.Tensor, *values: torch.Tensor) -> torch.Tensor:
        return closed_loop_step(sim, policy, integral_input, x1, dict(zip(keys, values, strict=True)), plant)

    jac = vmap(jacrev(one))
    parts = [jac(xi[i:i + chunk], *(traj[k][i:i + chunk] for k in keys)) for i in range(0, len(xi), chunk)]
    return torch.cat(parts) if parts else xi.new_zeros(0, xi.shape[-1], xi.shape[-1])
