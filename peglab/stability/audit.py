"""The stability audit of any policy with a mean action (docs/protocol.md): no rollouts, only Jacobians and equilibria.

From (mu, goal) draws of the training or the shifted distribution and states around them, it computes the policy
Jacobian dpi/ds with `vmap(jacrev(...))`, the 4x4 closed-loop Jacobian by autograd through the policy composed
with the physics (`jacobian.autograd_closed_loop_jacobian`, on a float64 copy of the policy; the peg's formula
derived by hand, `jacobian.closed_loop_jacobian`, is the tests' oracle), and the goal equilibrium (pi(0, sigma*)
= u* = [x_d, g(x_d) + f_d / K_sur], by damped Newton on sigma). It reports the fractions

- pred_gt_0.2 / pred_gt_0.4: draws whose predicted final error exceeds 0.2 / 0.4: the closed loop's own
  equilibrium near the goal (peglab.stability.equilibrium), its error where it settles, a failure where it is
  unstable or none is found; what the audit sets beside the rollouts' fractions above the same thresholds;
- eq_windup: draws with no equilibrium whose integral winds up, the loop's fast part following it (its error at
  the test's end is the predicted one);
- eq_missing: no sigma* reaches u* (a steady error or drift is certain);
- eq_unstable (= eq_unstable_osc + eq_unstable_drift): rho(J*) > 1 at the goal: the trajectory cannot settle
  there; oscillation if the leading eigenvalue is negative or complex, drift if it is real and > 1;
- frozen_unstable_contact: rho(J) >= 1 at sampled in-contact states where no command is clipped (neither
  necessary nor sufficient for failure);
- jury_violation_x / jury_violation_f: the per-channel Jury conditions fail at those states;
- not_certified: the network's Jacobian leaves the certified set (q = lam p, lam the nominal or within a learned
  range, no cross terms, h_lo <= p <= h_hi);
  1.0 for any unconstrained MLP by structure, 0 for C-PPO by construction.

Their names, in audit.csv's order, are `peglab.names.AUDIT_METRICS` (with a line on each: `AUDIT_MEANINGS`).
A channel whose command is clipped has a zero Jacobian row (the clip is flat there).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from peglab.config import AuditConfig, EnvConfig
from peglab.sim import sample_trajectories, surface
from peglab.stability.boundaries import jury_stable
from peglab.stability.bounds import CertifiedBounds
from peglab.stability.equilibrium import KINDS, WINDUP, as_float64, plant_of, solve_equilibrium
from peglab.stability.goal import policy_jacobian, solve_goal_equilibrium
from peglab.stability.jacobian import autograd_closed_loop_jacobian, spectral_radius

PREDICTED = {"pred_gt_0.2": 0.2, "pred_gt_0.4": 0.4}  # the predicted fractions and their thresholds


@dataclass
class AuditResult:
    fractions: dict[str, float]
    n: dict[str, int]  # the denominator of each fraction
    per_sample: dict[str, torch.Tensor]  # per (mu, goal) draw: K_sur, eq_found, rho_star, eq_unstable, ...


def as_state_fn(policy: nn.Module, integral_input: bool):
    """pi as a function of s = [e_x, e_f, sigma_x, sigma_f] (a policy without the integral input ignores sigma)."""
    if integral_input:
        return lambda s: policy(s[..., :2], s[..., 2:])
    return lambda s: policy(s[..., :2])


def _clip_mask(u: torch.Tensor, env: EnvConfig) -> torch.Tensor:
    lo = torch.tensor([env.u_x_clip[0], env.u_z_clip[0]], dtype=u.dtype, device=u.device)
    hi = torch.tensor([env.u_x_clip[1], env.u_z_clip[1]], dtype=u.dtype, device=u.device)
    return ((u > lo) & (u < hi)).to(u.dtype)  # 1 where the command passes unclipped


def audit_policy(policy: nn.Module, env: EnvConfig, cfg: AuditConfig, *, integral_input: bool,
                 bounds: CertifiedBounds, distribution: str, seed: int, device: torch.device | str = "cpu"
                 ) -> AuditResult:
    """Audit `policy` (a mean-action module of the policy's inputs) on `cfg.samples` draws of `distribution`."""
    device = torch.device(device)
    gen = torch.Generator(device=device).manual_seed(seed)
    n = cfg.samples
    t = sample_trajectories(env, n, gen, distribution, device)
    fn = as_state_fn(policy, integral_input)
    dt = float(env.dt)
    a_x, a_z = dt / t["tau_x"], dt / t["tau_z"]
    K = t["K_sur"]

    with torch.no_grad():
        # --- goal equilibrium
        g_star = surface(t["x_d"], t["K1"], t["K2"])
        u_star = torch.stack([t["x_d"], g_star + t["f_d"] / K], -1)
        inside = (_clip_mask(u_star, env) == 1).all(-1)
        sigma_star, found = solve_goal_equilibrium(fn, u_star, cfg.newton_iters, cfg.newton_tol)
        found = found & inside
        # the closed loop's Jacobians by autograd through the policy (a float64 copy) composed with the physics
        p64, plant = as_float64(policy), plant_of(env, torch.float64, device)
        t64 = {k: v.double() for k, v in t.items()}
        xi_star = torch.cat([u_star, sigma_star], -1).double()  # at the goal e = 0, so sigma_k-1 = sigma*
        J_star = autograd_closed_loop_jacobian(p64, integral_input, xi_star, t64, plant)
        rho_star, lead = spectral_radius(J_star)
        unstable = found & (rho_star > 1 + cfg.rho_tol)
        drift = unstable & (lead.imag.abs() <= 1e-12) & (lead.real > 0)
        osc = unstable & ~drift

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
        rho, _ = spectral_radius(autograd_closed_loop_jacobian(p64, integral_input, xi, t64, plant))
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

    eq = solve_equilibrium(policy, env, t, integral_input=integral_input, iters=cfg.newton_iters,
                           rho_tol=cfg.rho_tol)

    def frac(mask: torch.Tensor, among: torch.Tensor | None = None) -> tuple[float, int]:
        among = torch.ones_like(mask) if among is None else among
        m = int(among.sum())
        return (float((mask & among).sum()) / m if m else float("nan")), m

    values = {
        **{name: frac(eq.predicted_error > thr) for name, thr in PREDICTED.items()},
        "eq_windup": frac(eq.kind == KINDS.index(WINDUP)),
        "eq_missing": frac(~found), "eq_unstable": frac(unstable), "eq_unstable_osc": frac(osc),
        "eq_unstable_drift": frac(drift), "frozen_unstable_contact": frac(rho >= 1, c),
        "jury_violation_x": frac(~jury_x, c), "jury_violation_f": frac(~jury_f, c),
        "not_certified": frac(~certified),
    }
    return AuditResult(fractions={k: v[0] for k, v in values.items()}, n={k: v[1] for k, v in values.items()},
                       per_sample={"K_sur": K, "eq_found": found, "rho_star": rho_star, "eq_unstable": unstable,
                                   "predicted_error": eq.predicted_error, "equilibrium": eq.kind})
