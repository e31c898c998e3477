"""The stability toolkit against hand-derived and analytic results (the paper's III-B; docs/protocol.md)."""

from __future__ import annotations

import copy
import dataclasses
import math

import pytest
import torch
from conftest import defaults
from test_env import oracle_rollout, peak_to_peak
from torch.func import jacrev

from peglab import names
from peglab.algos.cppo import ConstraintConfig
from peglab.algos.cppo_mean import ConstrainedPegMean
from peglab.algos.pi_mean import PIController
from peglab.evaluation.rollout import rollout
from peglab.stability.audit import audit_policy
from peglab.stability.boundaries import (
    channel_jacobian,
    continuous_gain_bound,
    euler_gain_interval,
    jury_conditions,
    jury_stable,
    p_only_interval,
    pi_oscillation_boundary,
)
from peglab.stability.bounds import certified_bounds
from peglab.stability.goal import policy_jacobian
from peglab.stability.jacobian import closed_loop_jacobian, spectral_radius

DT = 0.002


# ------------------------------------------------------------------------------------- the paper's examples
def test_the_papers_continuous_examples():
    assert continuous_gain_bound(-1.0, 1.0) == 1.0  # dx/dt = -x + u: dpi/dx < 1
    assert continuous_gain_bound(-1.0, 20.0) == pytest.approx(0.05)  # dx/dt = -x + 20 u: dpi/dx < 0.05


@pytest.mark.parametrize("a1,a2", [(-1.0, 1.0), (-1.0, 20.0), (0.5, 3.0)])
def test_the_papers_euler_example_by_simulation(a1, a2):
    lo, hi = euler_gain_interval(a1, a2, DT)
    assert (lo, hi) == pytest.approx(((-2 / DT - a1) / a2, -a1 / a2))
    for gain, stable in ((lo * 0.95 + hi * 0.05, True), (hi - 0.05 * abs(hi - lo) * 0.01, True),
                         (hi + 0.05 * abs(hi), False), (lo - 0.05 * abs(lo), False)):
        x = 1.0
        for _ in range(20000):
            x = (1 + DT * a1) * x + DT * a2 * gain * x
        assert (abs(x) < 1.0) == stable, gain


# ------------------------------------------------------------------------------------- Jury = eigenvalues
def test_jury_region_equals_schur_stability_on_random_channels():
    g = torch.Generator().manual_seed(0)
    n = 20000
    kappa = torch.rand(n, generator=g, dtype=torch.float64) * 62 + 0.1
    a = torch.rand(n, generator=g, dtype=torch.float64) * 0.5 + 0.01
    p = (torch.rand(n, generator=g, dtype=torch.float64) * 1.4 - 0.2) * (2 / a - 1) / kappa
    q = (torch.rand(n, generator=g, dtype=torch.float64) * 1.2 - 0.1) * 2 * (2 / a - 1) / (kappa * DT)
    rho, _ = spectral_radius(channel_jacobian(p, q, a, kappa, DT))
    jury = jury_stable(p, q, a, kappa, DT)
    assert 0.2 < jury.double().mean() < 0.8  # both sides of the boundary are well sampled
    near = (rho - 1).abs() < 1e-9
    assert torch.equal(jury[~near], (rho < 1)[~near])


def test_jury_conditions_name_the_failure_mode():
    K = 31.0
    a = DT / 0.01
    c = jury_conditions(torch.tensor([0.1, 0.1, 0.3]), torch.tensor([-1.0, 100.0, 1.0]), a, K, DT)
    assert c["no_drift"].tolist() == [False, True, True]
    assert c["no_oscillation"].tolist() == [True, True, False]
    assert p_only_interval(a, K) == pytest.approx((-1 / 31, 9 / 31))
    assert p_only_interval(DT / 0.0437, 1.0)[1] == pytest.approx(42.7)


@pytest.mark.parametrize("K", [1.0, 15.0, 31.0])
def test_env_PI_force_gain_converges_inside_and_oscillates_outside(K):
    p = 4.5 / K
    q_crit = pi_oscillation_boundary(p, DT / 0.01, K, DT)
    assert q_crit == pytest.approx(4500 / K)
    err = oracle_rollout(K, [[5.0, p], [5.0, p]], [[50.0, 0.95 * q_crit], [50.0, 1.05 * q_crit]], [[2.0, 0.0]] * 2)
    p2p = peak_to_peak(err, 1)
    assert float(err[0, -200:, 1].abs().max()) < 1e-4 and p2p[1] > 0.3


# ------------------------------------------------------------------------------------- the 4x4 Jacobian
def test_closed_loop_jacobian_equals_autograd_of_the_true_step():
    """The hand-derived J (closed_loop_jacobian) against jacrev of one step of the nonlinear plant, in contact and in
    free space."""
    torch.manual_seed(0)
    env = defaults("env")
    net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2)).double()
    K, K1, K2, x_d, f_d = 20.0, 0.008, -0.006, 2.1, -1.2
    a = torch.tensor([DT / env.tau_x, DT / env.tau_z], dtype=torch.float64)

    def step(xi):  # xi = (x, z, sigma_{k-1}); the env's own equations, without clipping
        x, z, sig_prev = xi[0], xi[1], xi[2:]
        g = K1 * torch.sin(x) + K2 * torch.cos(x)
        f = K * torch.clamp(z - g, max=0.0)
        e = torch.stack([x_d - x, f_d - f])
        sig = sig_prev + DT * e
        u = net(torch.cat([e, sig]))
        y = torch.stack([x, z])
        return torch.cat([y + a * (u - y), sig])

    for z, contact in ((-0.05, True), (0.3, False)):
        xi = torch.tensor([1.9, z, 0.01, -0.02], dtype=torch.float64)
        J_true = jacrev(step)(xi)
        x = xi[0]
        g = K1 * torch.sin(x) + K2 * torch.cos(x)
        f = K * torch.clamp(xi[1] - g, max=0.0)
        e = torch.stack([x_d - x, f_d - f])
        s = torch.cat([e, xi[2:] + DT * e]).unsqueeze(0)
        Jp = policy_jacobian(lambda v: net(v), s)
        kappa = torch.tensor([K if contact else 0.0], dtype=torch.float64)
        gp = K1 * torch.cos(x) - K2 * torch.sin(x)
        J = closed_loop_jacobian(Jp[..., :2], Jp[..., 2:], kappa, gp.reshape(1), a[:1], a[1:], DT)[0]
        assert torch.allclose(J, J_true, atol=1e-12), contact


def _audit_like_states(env, n: int, distribution: str, seed: int):
    """Trajectories and states as the audit samples them: x near x_d, half in contact, sigma near zero."""
    from peglab.envs.peg.sim import sample_trajectories, surface

    gen = torch.Generator().manual_seed(seed)
    t = sample_trajectories(env, n, gen, distribution, torch.device("cpu"))
    contact = torch.arange(n) < n // 2
    x = t["x_d"] + 0.05 * (2 * torch.rand(n, generator=gen) - 1)
    g = surface(x, t["K1"], t["K2"])
    z = torch.where(contact, g - 3.0 * torch.rand(n, generator=gen).clamp(min=1e-3) / t["K_sur"],
                    g + 0.5 * torch.rand(n, generator=gen).clamp(min=1e-3))
    sig = 0.05 * (2 * torch.rand(n, 2, generator=gen) - 1)
    return t, x, z, contact, sig


@pytest.mark.parametrize("algo", ["pi", "ppo_tc", "ppo", "cppo"])
@pytest.mark.parametrize("distribution", ["train", "shifted"])
def test_the_autograd_jacobian_through_the_physics_equals_the_formula(algo, distribution):
    """peglab.stability.jacobian.autograd_closed_loop_jacobian (jacrev of the policy composed with sim.advance,
    under vmap) against the hand-derived formula on 512 random states, clipped commands included: float64
    policies agree to 1e-10 of the matrix's size, the float32 ones the audit runs to 1e-5 (up to 4.3e-6 seen)."""
    from peglab.cells.checkpoints import policy_at
    from peglab.cli import compose
    from peglab.envs.peg.audit import _clip_mask
    from peglab.envs.peg.sim import PegSim, Plant, surface_slope, tracking_error
    from peglab.learning.policy import mean_module
    from peglab.stability.audit import as_state_fn
    from peglab.stability.jacobian import autograd_closed_loop_jacobian

    torch.manual_seed(0)
    cfg = compose([f"algo={algo}", "net=16"])
    env = cfg.env
    plant = Plant(env.dt, torch.tensor([env.u_x_clip[0], env.u_z_clip[0]]),
                  torch.tensor([env.u_x_clip[1], env.u_z_clip[1]]), env.w_du, env.du_penalty, env.action_mode)
    policy32 = mean_module(policy_at(cfg, None, torch.device("cpu")))
    t32, x32, z32, contact, sig32 = _audit_like_states(env, 512, distribution, seed=3)
    policy64 = copy.deepcopy(policy32).double()
    for policy, dtype, tol in ((policy32, torch.float32, 1e-5), (policy64, torch.float64, 1e-10)):
        t = {k: v.to(dtype) for k, v in t32.items()}
        x, z, sig = x32.to(dtype), z32.to(dtype), sig32.to(dtype)
        p = Plant(plant.dt, plant.u_lo.to(dtype), plant.u_hi.to(dtype), plant.w_du, plant.du_penalty,
                  plant.action_mode)
        e = tracking_error(x, z, t)
        xi = torch.cat([torch.stack([x, z], -1), sig - env.dt * e], -1)  # sigma_{k-1}; the policy reads sigma_k
        S = torch.cat([e, sig], -1)
        fn = as_state_fn(policy, cfg.algo.integral_input)
        Jp = policy_jacobian(fn, S).to(torch.float64)
        Jp = Jp * _clip_mask(fn(S), env).double().unsqueeze(-1)  # a clipped channel is flat
        kappa = torch.where(contact, t["K_sur"], torch.zeros_like(t["K_sur"])).double()
        J = closed_loop_jacobian(Jp[..., :2], Jp[..., 2:], kappa, surface_slope(x, t["K1"], t["K2"]).double(),
                                 (env.dt / t["tau_x"]).double(), (env.dt / t["tau_z"]).double(), env.dt,
                                 env.action_mode)
        with torch.no_grad():
            J_auto = autograd_closed_loop_jacobian(PegSim, policy, cfg.algo.integral_input, xi, t, p)
        scale = J.abs().amax(dim=(-2, -1))
        err = float(((J_auto.double() - J).abs().amax(dim=(-2, -1)) / scale).max())
        assert err <= tol, (dtype, err)
    S = torch.cat([tracking_error(x32, z32, t32), sig32], -1)
    clipped = (_clip_mask(as_state_fn(policy32, cfg.algo.integral_input)(S), env) == 0).any(-1)
    if algo == "pi":
        assert clipped.any()  # the comparison covered clipped commands (PI's large gains hit the box)


# ------------------------------------------------------------------------------------- certified bounds
def test_certified_bounds_match_the_design_note():
    env = defaults("env")
    b = certified_bounds(env, ConstraintConfig())  # theta 0.9, training range
    assert b.lam == pytest.approx((23.9808, 125.0), rel=1e-5)
    assert b.x.limit == pytest.approx(41.7) and b.z.limit == pytest.approx(8 / 31)
    assert b.h_hi == pytest.approx((37.53, 0.2323), rel=5e-4) and b.h_lo == (0.5, 0.01)  # note rounds 0.23226
    r = certified_bounds(env, ConstraintConfig(certify_for="shifted", theta=[0.982, 0.971]))
    assert r.x.limit == pytest.approx(20.3617, rel=1e-4) and r.z.limit == pytest.approx(0.05735, rel=1e-3)
    assert r.h_hi == pytest.approx((20.0, 0.0557), rel=2e-3)  # cppo_robust's rounded bounds (docs/protocol.md)
    assert (r.x.tau_min, r.z.kappa_max) == pytest.approx((0.02185, 62.0))


@pytest.mark.parametrize("constraint,words", [
    (ConstraintConfig(theta=[1.0, 0.9]), "theta"),
    (ConstraintConfig(h_lo=[0.5, 0.5]), "h_lo"),
    (ConstraintConfig(certify_for="test"), "certify_for"),
])
def test_bounds_outside_the_certified_region_are_refused(constraint, words):
    with pytest.raises(ValueError, match=words):
        certified_bounds(defaults("env"), constraint)


# ------------------------------------------------------------------------------------- constrained actor
def _constrained_jacobian_checks(mean: ConstrainedPegMean, n: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([2.0, 5.0, 0.2, 0.05])
    S = (torch.rand(n, 4, generator=g) * 2 - 1) * scale * torch.exp(torch.randn(n, 1, generator=g))
    Jp = policy_jacobian(lambda s: mean(s[..., :2], s[..., 2:]), S)
    (lo_x, lo_f), (hi_x, hi_f) = mean.bounds.h_lo, mean.bounds.h_hi
    p = torch.stack([Jp[:, 0, 0], Jp[:, 1, 1]], -1)
    q = torch.stack([Jp[:, 0, 2], Jp[:, 1, 3]], -1)
    eps = 1e-6
    assert (p[:, 0] >= lo_x * (1 - eps)).all() and (p[:, 0] <= hi_x * (1 + eps)).all()
    assert (p[:, 1] >= lo_f * (1 - eps)).all() and (p[:, 1] <= hi_f * (1 + eps)).all()
    assert torch.allclose(q, p * torch.tensor(mean.bounds.lam, dtype=p.dtype), rtol=1e-5)
    cross = Jp[:, [0, 0, 1, 1], [1, 3, 0, 2]]
    assert (cross == 0).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("certify_for,theta", [("train", [0.9, 0.9]), ("shifted", [0.982, 0.971])])
def test_constrained_actor_slopes_stay_certified_for_every_input(seed, certify_for, theta):
    bounds = certified_bounds(defaults("env"), ConstraintConfig(certify_for=certify_for, theta=theta))
    torch.manual_seed(seed)
    mean = ConstrainedPegMean(bounds, hidden=(32, 32, 32), init_std=[0.5, 1.0, 3.0][seed])
    _constrained_jacobian_checks(mean, 100_000, seed)
    for k in range(3):  # random parameter perturbations, as large as training never makes them
        with torch.no_grad():
            for prm in mean.parameters():
                prm.add_(torch.randn_like(prm) * 1.0)
        _constrained_jacobian_checks(mean, 100_000, 10 * seed + k)


# ------------------------------------------------------------------------------------- the audit
def _audit_cfg(samples=20000):

    return dataclasses.replace(defaults("audit"), samples=samples)


def test_audit_of_a_PI_unstable_above_a_known_stiffness_matches_its_probability_mass():
    """K_sur (p + dt q / 2) = 9 at K_c = 21: the goal is unstable (oscillating) exactly for K_sur > 21."""
    env = defaults("env")
    K_c, p_f = 21.0, 0.2
    q_f = 2 * (9 / K_c - p_f) / DT
    pi = PIController(kp=[10.0, p_f], ki=[239.8, q_f], bias=[2.0, 0.0])
    bounds = certified_bounds(env, ConstraintConfig())
    res = audit_policy(pi, env, _audit_cfg(), integral_input=True, bounds=bounds, distribution="train", seed=7)
    mass = (31 - K_c) / 30
    sd = math.sqrt(mass * (1 - mass) / 20000)
    assert res.fractions["eq_missing"] == 0
    assert abs(res.fractions["eq_unstable"] - mass) < 4 * sd
    assert res.fractions["eq_unstable_osc"] == res.fractions["eq_unstable"]  # oscillation, not drift
    K = res.per_sample["K_sur"]
    assert torch.equal(res.per_sample["eq_unstable"], K > K_c)
    assert res.fractions["not_certified"] == 1.0  # its force slope leaves [h_lo, h_hi] and q != lam p

    # The rollouts agree: trajectories with K_sur clearly above K_c never settle, those clearly below do. The
    # oscillation's size is bounded by contact loss (about |f_d|), so with a small |f_d| some stay under the
    # paper's 0.2 threshold: "did not settle" is final_error > 1e-3 (settled ones end below 1e-5).
    out = rollout(pi, env, n=600, horizon=8000, seed=11, distribution="train", integral_input=True)
    unsettled = out["final_error"] > 1e-3
    K = out["K_sur"]
    assert not unsettled[K < K_c - 0.5].any() and float(out["final_error"][K < K_c - 0.5].max()) < 1e-5
    assert unsettled[K > K_c + 0.5].all()
    assert abs(float(unsettled.double().mean()) - mass) < 4 * math.sqrt(mass * (1 - mass) / 600)
    assert float((out["final_error"] > 0.2).double().mean()) <= float(unsettled.double().mean())


def test_audit_of_the_default_PI_finds_it_stable_on_training_and_flags_the_shifted_failures():
    from peglab.cli import compose

    cfg = compose(["algo=pi"])
    g = cfg.algo.pi
    pi = PIController(g.kp, g.ki, g.bias)
    bounds = certified_bounds(cfg.env, ConstraintConfig())
    train = audit_policy(pi, cfg.env, _audit_cfg(), integral_input=True, bounds=bounds, distribution="train", seed=1)
    assert train.fractions["eq_missing"] == train.fractions["eq_unstable"] == 0
    assert train.fractions["frozen_unstable_contact"] == 0
    shifted = audit_policy(pi, cfg.env, _audit_cfg(), integral_input=True, bounds=bounds, distribution="shifted",
                           seed=1)
    assert 0 < shifted.fractions["eq_unstable"] < 0.1  # small tau_z with large K_sur


def test_audit_of_an_unconstrained_policy_without_integral_finds_no_goal_equilibrium():
    env = defaults("env")
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    res = audit_policy(net, env, _audit_cfg(2000), integral_input=False,
                       bounds=certified_bounds(env, ConstraintConfig()), distribution="train", seed=0)
    assert res.fractions["eq_missing"] == 1.0 and res.fractions["not_certified"] == 1.0
    assert tuple(res.fractions) == tuple(res.n) == names.AUDIT_METRICS  # what it computes is what audit.csv names


def test_pi_default_gains_never_fail_on_the_training_distribution():
    from peglab.cli import compose

    cfg = compose(["algo=pi"])
    g = cfg.algo.pi
    out = rollout(PIController(g.kp, g.ki, g.bias), cfg.env, n=2000, horizon=cfg.env.test_horizon, seed=10**9,
                  distribution="train", integral_input=True)
    assert int((out["final_error"] > 0.2).sum()) == 0
    assert float(out["final_error"].max()) < 0.01


def test_constrained_env_config_must_be_absolute():
    from peglab.cli import compose

    with pytest.raises(ValueError, match="env.action_mode"):
        compose(["algo=cppo", "env.action_mode=incremental"])
    with pytest.raises(ValueError, match="algo.constraint.theta"):
        compose(["algo=cppo", "algo.constraint.theta=[1.2,0.9]"])


# ------------------------------------------------------------------------------------- LMI certificate
def test_lmi_certificate_reproduces_the_design_notes_rates():
    pytest.importorskip("cvxpy")
    from peglab.stability.lmi import certify_bounds

    env = defaults("env")
    nominal = certify_bounds(certified_bounds(env, ConstraintConfig()), env)
    assert len(nominal["z"]) == 12 and all(c.certified for c in nominal["z"])
    assert max(c.rho for c in nominal["z"]) == pytest.approx(0.99756, abs=2e-4)  # docs/cppo-variants.md
    assert nominal["x"][0].rho == pytest.approx(1 - 0.5 * 0.002 / (0.0437 - 0.002), abs=2e-4)  # 1 - c h_lo
    robust = certified_bounds(env, ConstraintConfig(certify_for="shifted", theta=[0.982, 0.971]))
    assert all(c.certified for cs in certify_bounds(robust, env).values() for c in cs)
    # the nominal bounds are not certified for the shifted range (they are not robust: cppo_robust's are)
    from dataclasses import replace

    nominal_on_shifted = replace(certified_bounds(env, ConstraintConfig()), certify_for="shifted")
    assert not all(c.certified for c in certify_bounds(nominal_on_shifted, env)["z"])


def test_lmi_certificate_without_cvxpy_says_how_to_install(monkeypatch):
    import peglab.stability.lmi as lmi

    monkeypatch.setattr(lmi, "have_cvxpy", lambda: False)
    with pytest.raises(ImportError, match=r"pip install 'peglab\[certify\]'"):
        lmi.certify_bounds(certified_bounds(defaults("env"), ConstraintConfig()), defaults("env"))
