"""The stability audit of any policy with a mean action, on any task (docs/protocol.md): no rollouts, only Jacobians
and equilibria.

From (mu, goal) draws of the training or the shifted distribution, it finds the goal equilibrium (pi(0, sigma*) =
u*, the command that holds the goal, by damped Newton on sigma; the peg's u* = [x_d, g(x_d) + f_d / K_sur], the
motor's the load torque), the closed-loop Jacobian there by autograd through the policy composed with the task's
physics (`jacobian.autograd_closed_loop_jacobian`, on a float64 copy of the policy; the peg's formula derived by
hand, `jacobian.closed_loop_jacobian`, is the tests' oracle), and the loop's own equilibrium near the goal
(peglab.stability.equilibrium). It reports the fractions

- pred_gt_0.2 / pred_gt_0.4: draws whose predicted final error exceeds 0.2 / 0.4: the closed loop's own
  equilibrium near the goal, its error where it settles, a failure where it is unstable or none is found; what the
  audit sets beside the rollouts' fractions above the same thresholds;
- eq_windup: draws with no equilibrium whose integral winds up, the loop's fast part following it (its error at
  the test's end is the predicted one);
- eq_missing: no sigma* reaches u* (a steady error or drift is certain);
- eq_unstable (= eq_unstable_osc + eq_unstable_drift): rho(J*) > 1 at the goal: the trajectory cannot settle
  there; oscillation if the leading eigenvalue is negative or complex, drift if it is real and > 1;
- and the task's own at states near the goal (its `local_audit`; the peg's: frozen_unstable_contact,
  jury_violation_x / _f, not_certified, peglab/envs/peg/audit.py).

Every name an audit may report, in audit.csv's order, is in `peglab.names.AUDIT_METRICS` (a line on each:
`AUDIT_MEANINGS`); a task's audit reports the generic ones and its own.
A channel whose command is clipped has a zero Jacobian row (the clip is flat there).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from peglab.config import AuditConfig
from peglab.envs import TaskConfig, task
from peglab.stability.bounds import CertifiedBounds
from peglab.stability.equilibrium import KINDS, WINDUP, solve_equilibrium
from peglab.stability.goal import solve_goal_equilibrium
from peglab.stability.jacobian import autograd_closed_loop_jacobian, spectral_radius
from peglab.stability.loop import as_float64, plant_of

PREDICTED = {"pred_gt_0.2": 0.2, "pred_gt_0.4": 0.4}  # the predicted fractions and their thresholds


@dataclass
class AuditResult:
    fractions: dict[str, float]
    n: dict[str, int]  # the denominator of each fraction
    per_sample: dict[str, torch.Tensor]  # per (mu, goal) draw: K_sur, eq_found, rho_star, eq_unstable, ...


def as_state_fn(policy: nn.Module, integral_input: bool, channels: int = 2):
    """pi as a function of s = [e, sigma] (each `channels` wide; a policy without the integral input ignores
    sigma): the peg's [e_x, e_f, sigma_x, sigma_f]."""
    if integral_input:
        return lambda s: policy(s[..., :channels], s[..., channels:])
    return lambda s: policy(s[..., :channels])


def audit_policy(policy: nn.Module, env: TaskConfig, cfg: AuditConfig, *, integral_input: bool,
                 bounds: CertifiedBounds | None, distribution: str, seed: int, device: torch.device | str = "cpu"
                 ) -> AuditResult:
    """Audit `policy` (a mean-action module of the policy's inputs) on `cfg.samples` draws of `distribution`: the
    goal's equilibrium and the loop's own (any task), then the task's own metrics at states near the goal (its
    `local_audit`: the peg's frozen Jacobians, Jury conditions and certified set, against `bounds`)."""
    device = torch.device(device)
    entry = task(env.name)
    sim, c = entry.simulator(), len(entry.channels)
    gen = torch.Generator(device=device).manual_seed(seed)
    n = cfg.samples
    t = sim.sample(env, n, gen, distribution, device)
    fn = as_state_fn(policy, integral_input, c)

    with torch.no_grad():
        # --- goal equilibrium
        goal_y, u_star = sim.goal(t)
        p64, plant = as_float64(policy), plant_of(env, torch.float64, device)
        inside = sim.passes(u_star, plant_of(env, u_star.dtype, device)).all(-1)
        sigma_star, found = solve_goal_equilibrium(fn, u_star, c, cfg.newton_iters, cfg.newton_tol)
        found = found & inside
        # the closed loop's Jacobians by autograd through the policy (a float64 copy) composed with the physics
        t64 = {k: v.double() for k, v in t.items()}
        xi_star = torch.cat([goal_y, sigma_star], -1).double()  # at the goal e = 0, so sigma_k-1 = sigma*
        J_star = autograd_closed_loop_jacobian(sim, p64, integral_input, xi_star, t64, plant)
        rho_star, lead = spectral_radius(J_star)
        unstable = found & (rho_star > 1 + cfg.rho_tol)
        drift = unstable & (lead.imag.abs() <= 1e-12) & (lead.real > 0)
        osc = unstable & ~drift
        local = {} if entry.local_audit is None else entry.audit_near_goal()(
            policy, fn, p64, env, cfg, t, t64, plant, found=found, sigma_star=sigma_star, bounds=bounds, gen=gen,
            integral_input=integral_input)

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
        "eq_unstable_drift": frac(drift),
        **{name: frac(*masks) for name, masks in local.items()},
    }
    return AuditResult(fractions={k: v[0] for k, v in values.items()}, n={k: v[1] for k, v in values.items()},
                       per_sample={**{k: t[k] for k in entry.params}, "eq_found": found, "rho_star": rho_star,
                                   "eq_unstable": unstable, "predicted_error": eq.predicted_error,
                                   "equilibrium": eq.kind})
