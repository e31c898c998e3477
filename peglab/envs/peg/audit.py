"""The peg's own audit metrics at states near the goal (its task entry's `local_audit`; peglab.stability.audit
computes the goal's and the loop's equilibria for any task): the frozen closed loop's spectral radius at sampled
in-contact states, the per-channel Jury conditions there, and whether the network's Jacobian stays in C-PPO's
certified set.

- frozen_unstable_contact: rho(J) >= 1 at sampled in-contact states where no command is clipped (neither
  necessary nor sufficient for failure);
- jury_violation_x / jury_violation_f: the per-channel Jury conditions fail at those states;
- not_certified: the network's Jacobian leaves the certified set (q = lam p, lam the nominal or within a learned
  range, no cross terms, h_lo <= p <= h_hi); 1.0 for any unconstrained MLP by structure, 0 for C-PPO by
  construction.
"""

from __future__ import annotations

import torch
from torch import nn

from peglab.config import AuditConfig
from peglab.envs.peg.config import PegConfig
from peglab.envs.peg.sim import PegSim, surface
from peglab.stability.boundaries import jury_stable
from peglab.stability.bounds import CertifiedBounds
from peglab.stability.goal import policy_jacobian
from peglab.stability.jacobian import autograd_closed_loop_jacobian, spectral_radius


def _clip_mask(u: torch.Tensor, env: PegConfig) -> torch.Tensor:
    lo = torch.tensor([env.u_x_clip[0], env.u_z_clip[0]], dtype=u.dtype, device=u.device)
    hi = torch.tensor([env.u_x_clip[1], env.u_z_clip[1]], dtype=u.dtype, device=u.device)
    return ((u > lo) & (u < hi)).to(u.dtype)  # 1 where the command passes unclipped


def near_goal(policy: nn.Module, fn, p64: nn.Module, env: PegConfig, cfg: AuditConfig, t: dict[str, torch.Tensor],
              t64: dict[str, torch.Tensor], plant, *, found: torch.Tensor, sigma_star: torch.Tensor,
              bounds: CertifiedBounds, gen: torch.Generator, integral_input: bool
              ) -> dict[str, tuple[torch.Tensor, torch.Tensor | None]]:
    """Each metric's (mask, the draws it counts among: None for all) on `cfg.samples` states near the goals of
    draws `t`, drawn from `gen` after the draws themselves (the audit's order)."""
    n, device, dt = cfg.samples, t["K_sur"].device, float(env.dt)
    a_x, a_z = dt / t["tau_x"], dt / t["tau_z"]
    K = t["K_sur"]
    # --- sampled states near the goal: x = x_d + U[-x_spread, x_spread], a share in contact with force in
    # [force_min, 0), the rest above the surface; sigma near sigma*
    contact = torch.arange(n, device=device) < int(round(cfg.contact_fraction * n))
    x = t["x_d"] + cfg.x_spread * (2 * torch.rand(n, generator=gen, device=device) - 1)
    g = surface(x, t["K1"], t["K2"])
    force = cfg.force_min * torch.rand(n, generator=gen, device=device)
    gap = (env.z0_range[1]) * torch.rand(n, generator=gen, device=device)
    z = torch.where(contact, g + force / K, g + gap)
    f = K * torch.clamp(z - g, max=0.0)
    e = torch.stack([t["x_d"] - x, t["f_d"] - f], -1)
    spread = torch.tensor(cfg.sigma_spread, device=device)
    sig = torch.where(found.unsqueeze(-1), sigma_star, torch.zeros_like(sigma_star))
    sig = sig + spread * (2 * torch.rand(n, 2, generator=gen, device=device) - 1)
    S = torch.cat([e, sig], -1)
    unclipped = _clip_mask(fn(S), env)  # 1 where a channel's command passes the clip
    Jp_net = policy_jacobian(fn, S).to(torch.float64)  # the network's own Jacobian
    Jp = Jp_net * unclipped.double().unsqueeze(-1)  # the closed loop's: a clipped channel is flat
    Pe, Ps = Jp[..., :2], Jp[..., 2:]
    xi = torch.stack([x, z, sig[:, 0] - dt * e[:, 0], sig[:, 1] - dt * e[:, 1]], -1).double()
    rho, _ = spectral_radius(autograd_closed_loop_jacobian(PegSim, p64, integral_input, xi, t64, plant))
    c = contact & (unclipped == 1).all(-1)  # local-loop metrics: in contact, both commands unclipped
    jury_x = jury_stable(Pe[:, 0, 0], Ps[:, 0, 0], a_x.double(), 1.0, dt)
    jury_f = jury_stable(Pe[:, 1, 1], Ps[:, 1, 1], a_z.double(), K.double(), dt)

    # --- the certified set (C-PPO's): structure, no cross terms, slope bounds, checked on the network's own
    # Jacobian (a clipped command is flat, which is non-expansive and keeps q = lam p)
    lam_lo = torch.tensor(bounds.lam_lo, dtype=torch.float64, device=device)  # = lam_hi = lam: fixed
    lam_hi = torch.tensor(bounds.lam_hi, dtype=torch.float64, device=device)
    lo = torch.tensor(bounds.h_lo, dtype=torch.float64, device=device)
    hi = torch.tensor(bounds.h_hi, dtype=torch.float64, device=device)
    Pe_n, Ps_n = Jp_net[..., :2], Jp_net[..., 2:]
    p_diag = torch.diagonal(Pe_n, dim1=-2, dim2=-1)
    q_diag = torch.diagonal(Ps_n, dim1=-2, dim2=-1)
    scale = 1 + p_diag.abs()
    cross = torch.stack([Pe_n[:, 0, 1], Pe_n[:, 1, 0], Ps_n[:, 0, 1], Ps_n[:, 1, 0]], -1).abs().amax(-1)
    tol = cfg.cert_rtol * lam_hi * scale  # q = lam p, lam in its range (one point unless learned)
    structure_ok = (q_diag >= lam_lo * p_diag - tol) & (q_diag <= lam_hi * p_diag + tol)
    bounds_ok = (p_diag >= lo * (1 - cfg.cert_rtol)) & (p_diag <= hi * (1 + cfg.cert_rtol))
    certified = (structure_ok & bounds_ok).all(-1) & (cross <= cfg.cert_rtol * scale.amax(-1))
    return {"frozen_unstable_contact": (rho >= 1, c), "jury_violation_x": (~jury_x, c),
            "jury_violation_f": (~jury_f, c), "not_certified": (~certified, None)}
