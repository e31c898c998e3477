"""The exact discrete closed-loop Jacobian of the peg task for any policy (design §4.1).

State xi_k = (x_k, z_k, sigma_x,k-1, sigma_f,k-1). With Pi_e = dpi/de and Pi_s = dpi/dsigma (2x2 each) at s_k,
A = diag(a_x, a_z) and E = de_k/d(x_k, z_k) = [[-1, 0], [kappa g'(x_k), -kappa]]:

    J = [[I - A + A (Pi_e + dt Pi_s) E,  A Pi_s],      (incremental commands: drop the "- A")
         [dt E,                          I     ]]
"""

from __future__ import annotations

import torch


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
