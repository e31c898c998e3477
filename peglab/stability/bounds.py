"""C-PPO's certified slope bounds (docs/cppo-variants.md), computed from the config: no bound is typed in code.

Per channel c (x: position, kappa = 1; z: force, kappa = K_sur), C-PPO reads r_c = e_c + lam_c sigma_c with
lam_c = 1/(tau_c - dt) from the NOMINAL time constant, and u_c = b_c + H_c(r_c) with h_lo <= H_c' <= h_hi. Along
this structure (q = lam p) the channel is Jury stable for the true plant (tau_t, kappa) iff

    a_t (1 + kappa p (1 + dt lam / 2)) < 2,   a_t = dt / tau_t,

so the largest certified slope over a set of plants is limit_c = min (2 tau_t/dt - 1) / (kappa_max (1 + dt lam/2)),
taken at the smallest tau_t and the largest kappa. At the nominal plant this is 2 (tau - dt) / (dt kappa) (41.7 for
position, 8/31 = 0.258 for force over K_sur <= 31). h_hi = theta * limit_c with a margin theta < 1.

`cppo_lam` learns lam_c within lam_range x the nominal one (docs/cppo-variants.md): the frozen-Jury limit is then
taken at the range's largest lam (where it is smallest), and a state-dependent slope at a lam off the nominal is
certified by the LMI of `peglab.stability.lmi` (`certify_lam_range`), not by the triangular form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol


class _Shift(Protocol):
    tau_rel: float
    K_sur_rel: float


class EnvLike(Protocol):
    """What the bounds read of an env config (`config.PegConfig` has it; this module imports no config)."""

    dt: float
    tau_x: float
    tau_z: float
    K_sur_range: Sequence[float]
    shift: _Shift


class ConstraintLike(Protocol):
    """What the bounds read of C-PPO's constraint section (`algos.cppo.ConstraintConfig`)."""

    certify_for: str
    theta: Sequence[float]
    h_lo: Sequence[float]
    lam_range: Sequence[float]


@dataclass(frozen=True)
class ChannelBounds:
    lam: float  # r = e + lam sigma: the nominal 1 / (tau - dt), where a learned lam starts
    h_lo: float
    h_hi: float
    limit: float  # the frozen-Jury limit h_hi is a fraction theta of
    tau_min: float  # the smallest true time constant certified for
    kappa_max: float  # the largest contact stiffness certified for
    lam_lo: float  # the range a learned lam may take (cppo_lam); lam_lo = lam_hi = lam: fixed (C-PPO)
    lam_hi: float

    @property
    def learned_lam(self) -> bool:
        return self.lam_lo < self.lam_hi


@dataclass(frozen=True)
class CertifiedBounds:
    x: ChannelBounds
    z: ChannelBounds
    certify_for: str

    @property
    def lam(self) -> tuple[float, float]:
        return self.x.lam, self.z.lam

    @property
    def h_lo(self) -> tuple[float, float]:
        return self.x.h_lo, self.z.h_lo

    @property
    def h_hi(self) -> tuple[float, float]:
        return self.x.h_hi, self.z.h_hi

    @property
    def lam_lo(self) -> tuple[float, float]:
        return self.x.lam_lo, self.z.lam_lo

    @property
    def lam_hi(self) -> tuple[float, float]:
        return self.x.lam_hi, self.z.lam_hi

    @property
    def learned_lam(self) -> bool:
        return self.x.learned_lam or self.z.learned_lam


def slope_limit(tau_min: float, kappa_max: float, lam: float, dt: float) -> float:
    return (2 * tau_min / dt - 1) / (kappa_max * (1 + dt * lam / 2))


def certified_bounds(env: EnvLike, constraint: ConstraintLike) -> CertifiedBounds:
    """lam_c, h_lo, h_hi for both channels, certified for the training or the shifted parameter range."""
    if constraint.certify_for not in ("train", "shifted"):
        raise ValueError(f"config key 'algo.constraint.certify_for' = {str(constraint.certify_for)!r} is invalid: "
                         "allowed values are train, shifted")
    shifted = constraint.certify_for == "shifted"
    lam_range = [float(v) for v in constraint.lam_range]
    if lam_range != [1.0, 1.0] and not (len(lam_range) == 2 and 0 < lam_range[0] < 1 < lam_range[1]):
        raise ValueError(f"config key 'algo.constraint.lam_range' = {list(constraint.lam_range)} is invalid: give "
                         "[1, 1] (lam fixed at the nominal 1/(tau - dt), C-PPO) or [lo, hi] factors of it with "
                         "0 < lo < 1 < hi (a learned lam starts at the nominal one, inside the range)")
    tau_rel = env.shift.tau_rel if shifted else 0.0
    k_max = env.K_sur_range[1] * (1 + env.shift.K_sur_rel) if shifted else env.K_sur_range[1]
    channels = []
    for i, (tau, kappa_max) in enumerate(((env.tau_x, 1.0), (env.tau_z, k_max))):
        key = "xz"[i]
        lam = 1.0 / (tau - env.dt)
        lam_lo, lam_hi = lam * lam_range[0], lam * lam_range[1]
        tau_min = tau * (1 - tau_rel)
        limit = slope_limit(tau_min, kappa_max, lam_hi, env.dt)  # decreasing in lam: the range's largest
        theta, h_lo = constraint.theta[i], constraint.h_lo[i]
        if not 0 < theta < 1:
            raise ValueError(f"config key 'algo.constraint.theta' = {list(constraint.theta)} is invalid: the "
                             f"{key} margin {theta} must lie in (0, 1) to stay inside the certified region")
        if limit <= 0:
            raise ValueError(f"no slope is certified for channel {key}: the smallest time constant "
                             f"{tau_min:.4g} is below dt/2 = {env.dt / 2}; reduce env.shift.tau_rel")
        h_hi = theta * limit
        if not 0 < h_lo < h_hi:
            raise ValueError(f"config key 'algo.constraint.h_lo' = {list(constraint.h_lo)} is invalid: the {key} "
                             f"lower bound {h_lo} must lie in (0, h_hi = {h_hi:.4g}) (theta {theta} x certified "
                             f"limit {limit:.4g})")
        channels.append(ChannelBounds(lam=lam, h_lo=h_lo, h_hi=h_hi, limit=limit, tau_min=tau_min,
                                      kappa_max=kappa_max, lam_lo=lam_lo, lam_hi=lam_hi))
    return CertifiedBounds(x=channels[0], z=channels[1], certify_for=constraint.certify_for)
