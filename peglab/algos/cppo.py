"""C-PPO (the paper's V-C; docs/cppo-variants.md), torch-free: its config section `algo.constraint`, its checks, and its
certified set. PPO's settings and critic, with an actor mean whose slopes are certified stable for every input
(`peglab.algos.cppo_mean`): `cppo` certified for the training distribution, `cppo_robust` for the shifted one."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from peglab.algos.registry import Algorithm, register
from peglab.schema.checks import check_positive, fail
from peglab.stability.bounds import CertifiedBounds, certified_bounds

SECTION = "constraint"


@dataclass
class ConstraintConfig:
    """C-PPO's constrained actor (docs/cppo-variants.md): per channel u_c = b_c + H_c(e_c + lam_c sigma_c),
    h_lo <= H_c' <= h_hi.

    The one section whose values live here rather than in YAML: two consumers read them, `algo=cppo` (its
    `constraint: {}` takes them, cppo_robust overrides two) and the stability audit of every policy whose algorithm
    certifies nothing, which checks against C-PPO's default set (`certified_set` with no section, reached through
    the registry: `registry.audit_reference`) without a constraint section to read it from."""

    certify_for: str = "train"  # train: K_sur <= K_sur_range max, nominal tau | shifted: the generalisation test's
    # range
    theta: list[float] = field(default_factory=lambda: [0.9, 0.9])  # margin per channel (x, f): h_hi = theta x
    # the certified limit; paper leaves open; chosen: 0.9
    h_lo: list[float] = field(default_factory=lambda: [0.5, 0.01])  # lower slope bounds (x, f): strict
    # contraction and a unique goal equilibrium (docs/cppo-variants.md)
    init_std: float = 0.5  # std of the raw monotone-net weights at init (larger saturate it: docs/cppo-variants.md)
    alpha0: float = 0.3  # initial gain knob m_c in (0, 1): initial slope h_lo + alpha0 (h_hi - h_lo)
    in_scale: list[float] = field(default_factory=lambda: [1.0, 5.0])  # fixed input scale of N_x, N_f (leaves the
    # bound unchanged)
    bias: list[float] = field(default_factory=lambda: [2.0, 0.0])  # initial b_x, b_z (mid of the x range; surface)
    lam_range: list[float] = field(default_factory=lambda: [1.0, 1.0])  # [lo, hi] factors of the nominal
    # lam = 1/(tau - dt) a learned lam may take, both channels; [1, 1]: lam fixed at the nominal (C-PPO); otherwise
    # certified by the LMI at validation (cppo_lam, docs/cppo-variants.md)


def certified_set(env: Any, constraint: ConstraintConfig | None = None) -> CertifiedBounds:
    """C-PPO's certified slope bounds for `env` (docs/protocol.md); with no section, the default design's: the set the
    stability audit checks every policy against."""
    return certified_bounds(env, constraint or ConstraintConfig())


def validate(algo: Any, env: Any) -> None:
    if env.action_mode != "absolute":
        fail("env.action_mode", env.action_mode, f"algo={algo.name} is certified for absolute commands only")
    c = algo.constraint
    for key in ("theta", "h_lo", "in_scale", "bias"):
        if len(getattr(c, key)) != 2:
            fail(f"algo.constraint.{key}", getattr(c, key), "must give one value per channel (x, f)")
    for key in ("init_std", "alpha0"):
        check_positive(f"algo.constraint.{key}", getattr(c, key))
    if not c.alpha0 < 1:
        fail("algo.constraint.alpha0", c.alpha0, "must lie in (0, 1)")
    bounds = certified_set(env, c)  # raises if the bounds leave the certified region
    if bounds.learned_lam:  # a lam off the nominal loses the triangular form's proof: the LMI must hold instead
        from peglab.stability.lmi import certify_lam_range

        try:
            failed = certify_lam_range(bounds, env)
        except ImportError as exc:
            fail("algo.constraint.lam_range", c.lam_range, f"a learned lam is certified by an LMI: {exc}")
        if failed:
            fail("algo.constraint.lam_range", c.lam_range, "no common metric (rho < 1) certifies "
                 + "; ".join(failed) + "; narrow the range or lower theta")


def actor_nets(width: int, depth: int) -> list[list[tuple[int, int]]]:
    """Its mean's matmuls: one monotone net R -> R per channel, `depth` hidden layers of `width` each."""
    return [[(1, width), *[(width, width)] * (depth - 1), (width, 1)] for _ in range(2)]


_COMMON = dict(mean="peglab.algos.cppo_mean:build", needs_integral=True, section=SECTION, validate=validate,
               certified=certified_set, cost_factor=1.5,  # its monotone nets' cost over PPO's (docs/architecture.md)
               actor_nets=actor_nets)
CPPO = register(Algorithm("cppo", "C-PPO: PPO on a mean whose slopes are certified stable for the training "
                          "distribution", **_COMMON), ConstraintConfig)
CPPO_ROBUST = register(Algorithm("cppo_robust", "C-PPO certified for the shifted distribution too "
                                 "(algo.constraint.certify_for=shifted)", **_COMMON))
CPPO_LAM = register(Algorithm("cppo_lam", "C-PPO with the integral ratio lam learned within an LMI-certified "
                              "range (algo.constraint.lam_range)", **_COMMON))
