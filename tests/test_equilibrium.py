"""The closed loop's own equilibrium (peglab.stability.equilibrium) on policies whose answer is known by hand, and
against the rollouts of the same trajectories."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import defaults

from peglab.algos.pi_mean import PIController
from peglab.envs.peg import PEG
from peglab.envs.peg.sim import PegSim, sample_trajectories, surface
from peglab.evaluation.rollout import rollout
from peglab.stability.equilibrium import KINDS, solve_equilibrium
from peglab.stability.loop import ClosedLoop, as_float64, plant_of


class Affine(torch.nn.Module):
    """u = u0 + diag(p) e: a proportional policy without the integral input."""

    def __init__(self, u0, p):
        super().__init__()
        self.u0 = torch.nn.Parameter(torch.tensor(u0))
        self.p = torch.nn.Parameter(torch.tensor(p))

    def forward(self, e):
        return self.u0 + self.p * e


def _trajectories(n, seed=0, distribution="train"):
    env = defaults("env")
    return env, sample_trajectories(env, n, torch.Generator().manual_seed(seed), distribution, torch.device("cpu"))


def test_a_proportional_policy_settles_at_the_equilibrium_worked_out_by_hand():
    """u = u0 + P e without the integral: x* = (u0_x + p_x x_d) / (1 + p_x), z* from z = u0_z + p_f (f_d - K (z -
    g(x*))) in contact; the steady errors e_x = (x_d - u0_x) / (1 + p_x), e_f = (f_d - K (u0_z - g(x*))) / (1 + p_f
    K);
    the closed loop's eigenvalues 1 - a_x (1 + p_x) and 1 - a_z (1 + p_f K). The rollouts of the same
    trajectories end there."""
    env, t = _trajectories(200)
    u0, p = (2.0, -0.3), (0.5, 0.05)
    policy = Affine(u0, p)
    eq = solve_equilibrium(policy, env, t, integral_input=False)
    T = {k: v.double() for k, v in t.items()}
    e_x = (T["x_d"] - u0[0]) / (1 + p[0])
    g = surface(T["x_d"] - e_x, T["K1"], T["K2"])  # the surface under x*, not under x_d
    K = T["K_sur"]
    e_f = (T["f_d"] - K * (u0[1] - g)) / (1 + p[1] * K)
    contact = K * (u0[1] + p[1] * e_f - g) < 0  # the equilibrium's z is below the surface
    assert contact.all()  # (u0_z = -0.3 is below every surface of the training distribution)
    assert eq.found.all() and torch.allclose(eq.e[:, 0], e_x, atol=1e-9)
    assert torch.allclose(eq.e[:, 1], e_f, atol=1e-9)
    a_x, a_z = env.dt / T["tau_x"], env.dt / T["tau_z"]
    rho = torch.maximum((1 - a_x * (1 + p[0])).abs(), (1 - a_z * (1 + p[1] * K)).abs())
    assert torch.allclose(eq.rho, rho, atol=1e-9)
    assert set(eq.kinds()) == {"stable"}
    assert torch.allclose(eq.predicted_error, torch.hypot(e_x, e_f), atol=1e-9)
    out = rollout(policy, env, n=200, horizon=8000, seed=0, distribution="train", integral_input=False,
                  trajectories=t)
    assert torch.allclose(out["final_error"].double(), eq.predicted_error, atol=1e-4)


def test_a_PI_policy_is_stable_at_the_goal_below_its_critical_stiffness_and_oscillates_above():
    """The audit's known example (test_stability): K_sur (p + dt q / 2) = 9 at K_c = 21; the equilibrium is the goal
    (e = 0) for every draw, stable below K_c and oscillating above, the prediction 0 and a failure."""
    env, t = _trajectories(400, seed=7)
    K_c, p_f = 21.0, 0.2
    pi = PIController(kp=[10.0, p_f], ki=[239.8, 2 * (9 / K_c - p_f) / env.dt], bias=[2.0, 0.0])
    eq = solve_equilibrium(pi, env, t, integral_input=True)
    K = t["K_sur"]
    assert eq.found.all() and float(eq.error.max()) < 1e-9
    kinds = eq.kinds()
    assert all(k == "stable" for k, k_sur in zip(kinds, K.tolist(), strict=True) if k_sur < K_c - 0.01)
    assert all(k == "oscillating" for k, k_sur in zip(kinds, K.tolist(), strict=True) if k_sur > K_c + 0.01)
    stable = eq.kind == KINDS.index("stable")
    assert float(eq.predicted_error[stable].max()) < 1e-9 and torch.isinf(eq.predicted_error[~stable]).all()


def test_a_goal_outside_the_box_winds_the_integral_up_and_the_rollout_ends_at_the_predicted_error():
    """Stiffness 0.5 and f_d = -2 put the goal's height at g - 4, below the box (u_z >= -3): no equilibrium exists,
    the force integral winds up, the height command sits clipped at -3, and the loop settles with e_x = 0 and
    e_f = f_d - K (-3 - g) (about -0.5): the `windup` kind, whose error the 16-second rollout ends at."""
    env, t = _trajectories(50, seed=3)
    t["K_sur"] = torch.full_like(t["K_sur"], 0.5)
    t["f_d"] = torch.full_like(t["f_d"], -2.0)
    pi = PIController(kp=[10.0, 0.2], ki=[239.8, 20.0], bias=[2.0, 0.0])
    eq = solve_equilibrium(pi, env, t, integral_input=True)
    g = surface(t["x_d"], t["K1"], t["K2"]).double()
    e_f = -2.0 - 0.5 * (-3.0 - g)
    assert not eq.found.any() and set(eq.kinds()) == {"windup"}
    assert torch.allclose(eq.e[:, 1], e_f, atol=1e-6) and float(eq.e[:, 0].abs().max()) < 1e-6
    out = rollout(pi, env, n=50, horizon=8000, seed=3, distribution="train", integral_input=True, trajectories=t)
    assert torch.allclose(out["final_error"].double(), eq.predicted_error, atol=1e-4)
    assert torch.allclose(out["final_z"].double(), torch.full((50,), -3.0, dtype=torch.float64), atol=1e-6)


def test_a_slowly_winding_integral_is_followed_to_where_it_has_brought_the_loop_by_the_tests_end():
    """The goal below the box as above, but a force integral gain of 0.05 winds up over minutes, not seconds: at a
    held sigma the height command is u_z = p e_f + q sigma (unclipped: it reaches -3 only after the test), so the
    fast part's error is e*(sigma) = (f_d - K (q sigma - g)) / (1 + K p), and d sigma / dt = e* gives e*(0)
    exp(a t) with a = -K q / (1 + K p). The prediction is that error at t = 16 s (1.27, not the 0.5 the box
    allows at the end of the wind-up), and the rollout ends there."""
    env, t = _trajectories(50, seed=3)
    K, f_d, p, q = 0.5, -2.0, 0.2, 0.05
    t["K_sur"], t["f_d"] = torch.full_like(t["K_sur"], K), torch.full_like(t["f_d"], f_d)
    pi = PIController(kp=[10.0, p], ki=[239.8, q], bias=[2.0, 0.0])
    eq = solve_equilibrium(pi, env, t, integral_input=True)
    g = surface(t["x_d"], t["K1"], t["K2"]).double()
    a, T = -K * q / (1 + K * p), env.test_horizon * env.dt
    e_f = (f_d + K * g) / (1 + K * p) * math.exp(a * T)
    assert set(eq.kinds()) == {"windup"} and float(eq.e[:, 0].abs().max()) < 1e-6
    assert torch.allclose(eq.e[:, 1], e_f, rtol=1e-3) and float(eq.e[:, 1].abs().min()) > 1.2
    assert float(eq.state[:, 1].min()) > -3 + 1  # the command never reached the box
    out = rollout(pi, env, n=50, horizon=env.test_horizon, seed=3, distribution="train", integral_input=True,
                  trajectories=t)
    assert torch.allclose(out["final_error"].double(), eq.predicted_error, rtol=2e-3)


def test_the_batched_jacobian_equals_jacrev_under_vmap():
    """ClosedLoop.jacobian (one backward pass per output of the batched step) against jacrev of the one-trajectory
    step under vmap, with and without the integral state, and with it held."""
    env, t = _trajectories(64, seed=5)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2))
    T = {k: v.double() for k, v in t.items()}
    plant = plant_of(env, torch.float64)
    rows = torch.arange(64)
    for integral, hold, d in ((True, None, 4), (False, None, 2), (True, torch.randn(64, 2, dtype=torch.float64), 2)):
        policy = as_float64(net) if integral else as_float64(torch.nn.Sequential(torch.nn.Linear(2, 2)))
        fn = (lambda e, s, p=policy: p(torch.cat([e, s], -1))) if integral else policy
        loop = ClosedLoop(PegSim, fn, integral, T, plant, hold=hold)
        xi = torch.cat([T["x_d"][:, None] + 0.1 * torch.randn(64, 1, dtype=torch.float64),
                        -0.01 * torch.rand(64, 1, dtype=torch.float64),
                        0.1 * torch.randn(64, 2, dtype=torch.float64)], -1)[:, :d]
        a, b = loop.jacobian(xi, rows), loop.jacobian_vmap(xi, rows)
        assert a.shape == (64, d, d) and torch.allclose(a, b, atol=1e-12), (integral, hold is None)
        assert math.isfinite(float(a.abs().max()))


def test_reaudit_gives_an_older_cell_the_audit_and_predictions_a_new_run_writes(tiny_cfg, tmp_path):
    """A tiny cell, then the same cell as an older peglab left it (eval.csv without its five added columns, audit.csv
    without pred_gt_* / eq_windup, checksums renewed): `peglab reaudit` gives it back the very predictions and audit
    rows the run wrote, keeps every measured number, leaves final_x / final_z empty (the rollout did not keep them),
    records itself, and the aggregator still verifies the cell."""
    import json

    import pandas as pd

    from peglab import names
    from peglab.aggregate.__main__ import main as aggregate_main
    from peglab.cells.store import CellFiles
    from peglab.cli.reaudit import main as reaudit_main
    from peglab.jobs import run_cell

    cfg = tiny_cfg()
    run_cell(cfg, tmp_path / "sweep" / "cell")
    files = CellFiles(tmp_path / "sweep" / "cell")
    new_eval = pd.read_csv(files.eval.path, keep_default_na=False)
    new_audit = pd.read_csv(files.audit.path, keep_default_na=False)
    added = list(names.added_eval_columns(PEG))
    new_eval.drop(columns=added).to_csv(files.eval.path, index=False)
    new_audit[~new_audit["metric"].isin(["pred_gt_0.2", "pred_gt_0.4", "eq_windup"])].to_csv(files.audit.path,
                                                                                             index=False)
    files.write_provenance(checksums=files.checksums())
    summary = files.read_summary()
    files.write_summary({**summary, "audit": {k: v for k, v in summary["audit"].items() if "pred_gt" not in k}})
    assert reaudit_main([str(tmp_path / "sweep")]) == 0
    assert files.read_summary() == summary  # its audit section from the new rows, the rest as it was
    again = pd.read_csv(files.eval.path, keep_default_na=False)
    assert tuple(again.columns) == names.eval_columns(PEG)
    pd.testing.assert_frame_equal(again.drop(columns=added), new_eval.drop(columns=added))
    for c in names.PREDICTION_COLUMNS:
        assert again[c].astype(str).tolist() == new_eval[c].astype(str).tolist(), c
    assert (again[names.FINAL_X] == "").all() and (again[names.FINAL_Z] == "").all()
    audit = pd.read_csv(files.audit.path, keep_default_na=False)
    pd.testing.assert_frame_equal(audit.sort_values(["mark", "distribution", "metric"]).reset_index(drop=True),
                                  new_audit.sort_values(["mark", "distribution", "metric"]).reset_index(drop=True))
    prov = json.loads(files.provenance.read_text())
    assert len(prov["reaudits"]) == 1 and prov["checksums"] == files.checksums()
    assert aggregate_main([str(tmp_path / "sweep")]) == 0  # its checksums verify
    assert reaudit_main([str(tmp_path / "nothing")]) == 2


def test_a_force_gain_past_the_flip_boundary_settles_onto_the_period_two_cycle_the_audit_finds():
    """u_z = u0_z + p_f e_f alone in the force loop: its eigenvalue 1 - a_z (1 + p_f K) passes -1 at K = (2 / a_z -
    1) / p_f (25.71 for p_f = 0.35, a_z = 0.2): stable below, a flip above. Above, the audit searches the period-2
    cycle (contact lost every other step bounds it); where it finds a stable one, the rollout oscillates and its
    final error, a 5-step mean over a cycle of errors a, b, lies between (3a + 2b) / 5 and (2a + 3b) / 5."""
    env, t = _trajectories(300, seed=2)
    p_f = 0.35
    policy = Affine((2.0, -0.3), (0.5, p_f))
    eq = solve_equilibrium(policy, env, t, integral_input=False)
    K = t["K_sur"].double()
    k_flip = (2 / (env.dt / env.tau_z) - 1) / p_f
    kinds = eq.kinds()
    assert all((k == "stable") == (k_sur < k_flip) for k, k_sur in zip(kinds, K.tolist(), strict=True))
    cyc = torch.tensor([k == "cycle" for k in kinds])
    assert int(cyc.sum()) >= 10
    out = rollout(policy, env, n=300, horizon=8000, seed=2, distribution="train", integral_input=False,
                  trajectories=t, tail_window=1000)
    assert (out["failure_class"][cyc] == 0).all()  # peglab.evaluation.failures: oscillating
    a, b = eq.cycle[cyc, 0], eq.cycle[cyc, 1]
    lo, hi = torch.minimum(3 * a + 2 * b, 2 * a + 3 * b) / 5, torch.maximum(3 * a + 2 * b, 2 * a + 3 * b) / 5
    measured = out["final_error"][cyc].double()
    assert ((measured >= lo - 1e-3) & (measured <= hi + 1e-3)).all()
    assert torch.allclose(eq.predicted_error[cyc], (a + b) / 2)


def test_the_goal_integral_state_is_found_where_a_full_newton_step_overshoots():
    """pi(0, sigma) = 3 tanh(4 (sigma - 0.5)) + 0.01 sigma per channel, u* = 0.5: the full Newton step from
    sigma = 0 lands at 3.95 on the flat part, a little lower in residual than at 0 (2.54 against 3.39), where the
    first-improving halving stalled (found by ppo_tc 3x32 seed 4 at paper5000: half its draws); the step scaled to
    its smallest residual converges to the root (bisection)."""
    from peglab.stability.goal import solve_goal_equilibrium

    def fn(S):
        s = S[..., 2:]
        return 3 * torch.tanh(4 * (s - 0.5)) + 0.01 * s

    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if 3 * math.tanh(4 * (mid - 0.5)) + 0.01 * mid < 0.5 else (lo, mid)
    sigma, ok = solve_goal_equilibrium(fn, torch.full((1, 2), 0.5, dtype=torch.float64), 2, 50, 1e-12)
    assert ok.all()
    assert sigma.tolist() == [pytest.approx([lo, lo], abs=1e-10)]


def test_the_goal_integral_state_is_found_from_the_start_grid_where_sigma_zero_cannot_move():
    """pi(0, sigma) = 2 cos(sigma) - 1 per channel, u* = -2: sigma = 0 is a maximum of the map (dpi/dsigma = 0, no
    Newton step), so the single start there stalled with residual 3 and the audit read windup (a start that cannot
    reach the root: ppo_tc 3x256 seed 2 of overfitting-workstation read windup so on 998 of 1000 draws whose rollouts
    settled); from the grid point with the shortest Newton step to u* (|sigma| = 10^(1/3)) Newton converges to a
    root, |sigma| = 2 pi / 3."""
    from peglab.stability.goal import solve_goal_equilibrium

    def fn(S):
        return 2 * torch.cos(S[..., 2:]) - 1

    u_star = torch.full((3, 2), -2.0, dtype=torch.float64)
    sigma, ok = solve_goal_equilibrium(fn, u_star, 2, 50, 1e-12)
    assert ok.all()
    assert sigma.abs().flatten().tolist() == pytest.approx([2 * math.pi / 3] * 6, abs=1e-9)
    assert not solve_goal_equilibrium(fn, u_star, 2, 50, 1e-12, starts=0)[1].any()


def test_the_start_grid_is_zero_and_a_symmetric_log_scale_per_channel_within_its_budget():
    from peglab.stability.goal import start_grid

    one = start_grid(1, torch.float64, "cpu")
    assert one.shape == (39, 1) and one[0, 0] == 0
    assert sorted(one[1:20, 0].tolist()) == pytest.approx([10 ** (k / 3) for k in range(-9, 10)])
    assert torch.equal(one[20:], -one[1:20])
    assert start_grid(2, torch.float64, "cpu").shape == (39 ** 2, 2)
    three = start_grid(3, torch.float64, "cpu")
    assert len(three) <= 4096 and three.shape[1] == 3 and (three == 0).all(-1).any()


def test_grid_starts_rank_by_the_newton_step_and_put_a_singular_point_last():
    """pi(0, sigma) = 2 cos(sigma) - 1, u* = -2, on the 1-channel grid: at sigma = +-10^(1/3) = +-2.1544 the map is
    -2.1020 with slope -+1.6690, a step of 0.0612 (by hand), the shortest of the grid; sigma = 0 (slope 0, no step
    reaches u*) ranks last."""
    from peglab.stability.goal import _grid_starts, start_grid

    grid = start_grid(1, torch.float64, "cpu")
    u_star = torch.full((1, 1), -2.0, dtype=torch.float64)
    order = _grid_starts(lambda S: 2 * torch.cos(S[..., 1:]) - 1, grid, u_star, len(grid))[0]
    assert sorted(grid[order[:2], 0].tolist()) == pytest.approx([-10 ** (1 / 3), 10 ** (1 / 3)])
    assert grid[order[-1], 0] == 0
    step = (-2 - (2 * math.cos(10 ** (1 / 3)) - 1)) / (-2 * math.sin(10 ** (1 / 3)))
    assert abs(step) == pytest.approx(0.0612, abs=1e-4)
