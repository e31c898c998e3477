"""An optional certificate for C-PPO's bounds: a common quadratic metric over the vertices (design §8.2).

For one channel in coordinates (y, sigma), along design A's structure (q = lam p), the closed-loop Jacobian

    J = [[1 - a - a m (1 + dt lam), a lam p], [-dt kappa, 1]],   m = kappa p,

is multilinear in (a, kappa, p): affine in each one with the others fixed. Over the box p in [h_lo, h_hi],
kappa in a K_sur interval and a in [dt/tau_max, dt/tau_min], every Jacobian the state-dependent policy can
produce is therefore a convex combination of the 8 corner Jacobians. If one P > 0 satisfies
J_i^T P J_i <= rho^2 P at all of them, every switching sequence contracts at rate rho in the metric P, which
certifies the bounds for that interval. One metric for all K_sur is infeasible (design §8.2), so the K_sur range
is split into geometric intervals, one metric each; rho* is found by bisection. Needs the `certify` extra (cvxpy).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from peglab.config import EnvConfig
from peglab.stability.bounds import CertifiedBounds, ChannelBounds

INSTALL_HINT = "the LMI certificate needs cvxpy: pip install 'peglab[certify]'"


def have_cvxpy() -> bool:
    try:
        import cvxpy  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class IntervalCertificate:
    kappa: tuple[float, float]
    rho: float  # the smallest contraction rate found (inf when no metric exists at rho < 1)

    @property
    def certified(self) -> bool:
        return self.rho < 1


def vertices(b: ChannelBounds, kappa: tuple[float, float], a: tuple[float, float], dt: float) -> list[np.ndarray]:
    lo, hi = b.h_lo, b.h_hi
    out = []
    for aa, k, p in itertools.product(a, kappa, (lo, hi)):
        out.append(np.array([[1 - aa - aa * k * p * (1 + dt * b.lam), aa * b.lam * p], [-dt * k, 1.0]]))
    return out


def _feasible(Js: list[np.ndarray], rho: float) -> bool:
    import cvxpy as cp

    P = cp.Variable((2, 2), symmetric=True)
    cons = [P >> np.eye(2)]
    cons += [J.T @ P @ J - rho**2 * P << 0 for J in Js]
    prob = cp.Problem(cp.Minimize(0), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return False
    return prob.status in ("optimal", "optimal_inaccurate")


def certify_channel(b: ChannelBounds, kappa_range: tuple[float, float], tau_range: tuple[float, float], dt: float,
                    intervals: int = 12, tol: float = 1e-4) -> list[IntervalCertificate]:
    """rho* per geometric kappa interval (for position pass kappa_range = (1, 1) and intervals = 1)."""
    if not have_cvxpy():
        raise ImportError(INSTALL_HINT)
    k_lo, k_hi = kappa_range
    edges = [k_lo * (k_hi / k_lo) ** (i / intervals) for i in range(intervals + 1)] if k_hi > k_lo else [k_lo] * 2
    a = (dt / tau_range[1], dt / tau_range[0])
    out = []
    for k0, k1 in zip(edges[:-1], edges[1:], strict=True):
        Js = vertices(b, (k0, k1), a, dt)
        if not _feasible(Js, 1.0 - 1e-9):
            out.append(IntervalCertificate((k0, k1), math.inf))
            continue
        lo, hi = 0.0, 1.0
        while hi - lo > tol:
            mid = (lo + hi) / 2
            lo, hi = (lo, mid) if _feasible(Js, mid) else (mid, hi)
        out.append(IntervalCertificate((k0, k1), hi))
    return out


def certify_bounds(bounds: CertifiedBounds, env: EnvConfig, intervals: int = 12
                   ) -> dict[str, list[IntervalCertificate]]:
    """Certify both channels of `bounds` for the parameter range they claim (bounds.certify_for)."""
    shifted = bounds.certify_for == "shifted"
    rel = env.shift.tau_rel if shifted else 0.0
    out = {}
    for key, b, tau, kappa_lo in (("x", bounds.x, env.tau_x, 1.0), ("z", bounds.z, env.tau_z, None)):
        k_range = (1.0, 1.0) if kappa_lo else (env.shift.K_sur_min if shifted else env.K_sur_range[0], b.kappa_max)
        out[key] = certify_channel(b, k_range, (tau * (1 - rel), tau * (1 + rel)), env.dt,
                                   intervals=1 if kappa_lo else intervals)
    return out
