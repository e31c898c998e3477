"""Analytic stability boundaries (the paper's III-B; docs/protocol.md), as small pure functions of tensors or floats.

One channel of the peg task in coordinates (y, sigma), with p = du/de, q = du/dsigma, a = dt/tau and kappa = de/dy
(1 for position, K_sur for force in contact), absolute commands:

    J_c = [[1 - a (1 + kappa (p + dt q)), a q],
           [-dt kappa,                    1  ]]

is Schur stable iff (Jury) kappa q > 0 (else drift), a (1 + kappa (p + dt q / 2)) < 2 (else oscillation) and
1 + kappa p > 0. With q = 0 (P only) the first condition degenerates to marginal stability and the region is
-1/kappa < p < (2/a - 1)/kappa.
"""

from __future__ import annotations

import torch


# ----------------------------------------------------------------------------- the paper's scalar examples
def continuous_gain_bound(a1: float, a2: float) -> float:
    """dx/dt = a1 x + a2 u with u = pi(x), a2 > 0: stable iff a1 + a2 dpi/dx < 0, i.e. dpi/dx < -a1/a2."""
    if a2 <= 0:
        raise ValueError(f"a2 = {a2} must be > 0")
    return -a1 / a2


def euler_gain_interval(a1: float, a2: float, dt: float) -> tuple[float, float]:
    """Explicit Euler at dt: stable iff -2/dt < a1 + a2 dpi/dx < 0; returns the open dpi/dx interval."""
    if a2 <= 0 or dt <= 0:
        raise ValueError(f"a2 = {a2} and dt = {dt} must be > 0")
    return (-2.0 / dt - a1) / a2, -a1 / a2


# ----------------------------------------------------------------------------- one channel of the peg task
def channel_jacobian(p, q, a, kappa, dt) -> torch.Tensor:
    """The 2x2 closed-loop Jacobian J_c (broadcast over tensor arguments; last two dims are the matrix)."""
    p, q, a, kappa = (torch.as_tensor(v, dtype=torch.float64) for v in (p, q, a, kappa))
    p, q, a, kappa = torch.broadcast_tensors(p, q, a, kappa)
    row0 = torch.stack([1 - a * (1 + kappa * (p + dt * q)), a * q], -1)
    row1 = torch.stack([-dt * kappa, torch.ones_like(p)], -1)
    return torch.stack([row0, row1], -2)


def jury_conditions(p, q, a, kappa, dt) -> dict[str, torch.Tensor]:
    """The three Jury conditions of J_c: each True where it holds."""
    p, q, a, kappa = (torch.as_tensor(v, dtype=torch.float64) for v in (p, q, a, kappa))
    return {
        "no_drift": kappa * q > 0,  # P(1) > 0
        "no_oscillation": a * (1 + kappa * (p + dt * q / 2)) < 2,  # P(-1) > 0
        "det_inside": 1 + kappa * p > 0,  # |c0| < 1 (its upper half follows from the other two)
    }


def jury_stable(p, q, a, kappa, dt) -> torch.Tensor:
    c = jury_conditions(p, q, a, kappa, dt)
    return c["no_drift"] & c["no_oscillation"] & c["det_inside"]


def p_only_interval(a: float, kappa: float) -> tuple[float, float]:
    """P-only region -1/kappa < p < (2/a - 1)/kappa (position: p < 42.7; force: p < 9/K_sur)."""
    return -1.0 / kappa, (2.0 / a - 1.0) / kappa


def pi_oscillation_boundary(p, a: float, kappa: float, dt: float):
    """The largest integral gain q for proportional gain p before period-2 oscillation: kappa (p + dt q/2) = 2/a - 1."""
    return 2.0 * ((2.0 / a - 1.0) / kappa - p) / dt
