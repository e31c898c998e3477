"""An optional certificate for C-PPO's bounds: a common quadratic metric over the vertices (docs/cppo-variants.md).

For one channel in coordinates (y, sigma), along C-PPO's structure (q = lam p), the closed-loop Jacobian

    J = [[1 - a - a m (1 + dt lam), a lam p], [-dt kappa, 1]],   m = kappa p,

is multilinear in (a, kappa, p): affine in each one with the others fixed. Over the box p in [h_lo, h_hi],
kappa in a K_sur interval and a in [dt/tau_max, dt/tau_min], every Jacobian the state-dependent policy can
produce is therefore a convex combination of the 8 corner Jacobians. If one P > 0 satisfies
J_i^T P J_i <= rho^2 P at all of them, every switching sequence contracts at rate rho in the metric P, which
certifies the bounds for that interval. One metric for all K_sur is infeasible (docs/cppo-variants.md), so the
K_sur range is split into geometric intervals, one metric each; rho* is found by bisection. Needs the `certify`
extra (cvxpy).

A learned lam (cppo_lam) adds lam as a fourth factor: J is multilinear in (a, kappa, p, lam) too, so one metric
over the 16 corners of a (kappa, lam) cell certifies every lam inside it and every state-dependent slope. lam is a
parameter, constant over a rollout, so each lam cell may have its own metric: `certify_lam_range` halves (in
ratio) every cell that has none, down to MIN_LAM_RATIO (docs/cppo-variants.md).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from peglab.envs.peg.config import PegConfig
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


MIN_LAM_RATIO = 1.02  # the narrowest lam cell certify_lam_range tries before it calls a range uncertified


def vertices(b: ChannelBounds, kappa: tuple[float, float], a: tuple[float, float], dt: float,
             lam: tuple[float, ...] | None = None) -> list[np.ndarray]:
    """The corner Jacobians over a, kappa, p in [h_lo, h_hi] and lam (the nominal one unless given)."""
    lo, hi = b.h_lo, b.h_hi
    out = []
    for aa, k, p, ll in itertools.product(a, kappa, (lo, hi), lam or (b.lam,)):
        out.append(np.array([[1 - aa - aa * k * p * (1 + dt * ll), aa * ll * p], [-dt * k, 1.0]]))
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
    edges = _kappa_edges(kappa_range, intervals)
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


def _kappa_edges(kappa_range: tuple[float, float], intervals: int) -> list[float]:
    k_lo, k_hi = kappa_range
    return [k_lo * (k_hi / k_lo) ** (i / intervals) for i in range(intervals + 1)] if k_hi > k_lo else [k_lo] * 2


def _ranges(bounds: CertifiedBounds, env: PegConfig, intervals: int):
    """Per channel: (key, bounds, kappa range, tau range, kappa intervals) for the range `bounds` claim."""
    shifted = bounds.certify_for == "shifted"
    rel = env.shift.tau_rel if shifted else 0.0
    for key, b, tau in (("x", bounds.x, env.tau_x), ("z", bounds.z, env.tau_z)):
        position = key == "x"
        k_range = (1.0, 1.0) if position else (env.shift.K_sur_min if shifted else env.K_sur_range[0], b.kappa_max)
        yield key, b, k_range, (tau * (1 - rel), tau * (1 + rel)), 1 if position else intervals


def certify_lam_range(bounds: CertifiedBounds, env: PegConfig, intervals: int = 12) -> list[str]:
    """Where a learned lam in [lam_lo, lam_hi] has no metric (empty: certified): per channel and kappa interval,
    lam cells split in two (geometrically) until each has a metric at rho < 1, or is narrower than MIN_LAM_RATIO."""
    if not have_cvxpy():
        raise ImportError(INSTALL_HINT + " (a lam_range other than [1, 1] is certified by it)")
    key = (bounds, float(env.dt), float(env.tau_x), float(env.tau_z), tuple(map(float, env.K_sur_range)),
           float(env.shift.tau_rel), float(env.shift.K_sur_min), intervals)  # everything _ranges reads
    if key not in _LAM_CERTIFICATES:  # every validation of the same config asks again (cvxpy solves anew)
        _LAM_CERTIFICATES[key] = _uncertified_lam_cells(bounds, env, intervals)
    return list(_LAM_CERTIFICATES[key])


_LAM_CERTIFICATES: dict[tuple, tuple[str, ...]] = {}


def _uncertified_lam_cells(bounds: CertifiedBounds, env: PegConfig, intervals: int) -> tuple[str, ...]:
    failed = []
    for key, b, k_range, tau_range, n in _ranges(bounds, env, intervals):
        a = (env.dt / tau_range[1], env.dt / tau_range[0])
        edges = _kappa_edges(k_range, n)
        for k0, k1 in zip(edges[:-1], edges[1:], strict=True):
            cells = [(b.lam_lo, b.lam_hi)]
            while cells:
                l0, l1 = cells.pop()
                if _feasible(vertices(b, (k0, k1), a, env.dt, (l0, l1)), 1.0 - 1e-9):
                    continue
                if l1 / l0 <= MIN_LAM_RATIO:
                    failed.append(f"{key}: K_sur [{k0:.3g}, {k1:.3g}], lam [{l0:.4g}, {l1:.4g}]")
                    break
                mid = math.sqrt(l0 * l1)
                cells += [(l0, mid), (mid, l1)]
    return tuple(failed)


def certify_bounds(bounds: CertifiedBounds, env: PegConfig, intervals: int = 12
                   ) -> dict[str, list[IntervalCertificate]]:
    """Certify both channels of `bounds` (at the nominal lam) for the parameter range they claim (certify_for)."""
    return {key: certify_channel(b, k_range, tau_range, env.dt, intervals=n)
            for key, b, k_range, tau_range, n in _ranges(bounds, env, intervals)}
