"""Where a policy's slopes sit against the certified bounds (peglab.evaluation.activity), on policies whose slope is
known."""

from __future__ import annotations

import torch
from conftest import defaults

from peglab.algos.cppo import certified_set
from peglab.algos.pi_mean import PIController
from peglab.envs.peg.sim import sample_trajectories, tracking_error
from peglab.evaluation.activity import slope_activity, visited_states


def test_the_states_kept_are_every_kth_the_policy_reads_and_noise_changes_the_path_not_the_start():
    env = defaults("env")
    pi = PIController(kp=[10.0, 0.2], ki=[239.8, 20.0], bias=[2.0, 0.0])
    S = visited_states(pi, env, n=4, seed=9, distribution="train", integral_input=True, horizon=100, every=20)
    assert S.shape == (20, 4)
    t = sample_trajectories(env, 4, torch.Generator().manual_seed(9), "train", torch.device("cpu"))
    e0 = tracking_error(t["x0"], t["z0"], t)
    assert torch.allclose(S[:4, :2], e0) and torch.allclose(S[:4, 2:], env.dt * e0)  # step 0: the initial state
    noisy = visited_states(pi, env, n=4, seed=9, distribution="train", integral_input=True, horizon=100, every=20,
                           noise_std=torch.tensor([0.05, 0.05]))
    assert torch.equal(noisy[:4], S[:4]) and not torch.allclose(noisy[4:], S[4:])


def test_a_linear_policy_sits_at_the_bound_its_gain_is_at_and_nowhere_else():
    env = defaults("env")
    b = certified_set(env)
    S = visited_states(PIController(kp=[1.0, 0.1], ki=[1.0, 1.0], bias=[2.0, 0.0]), env, n=8, seed=1,
                       distribution="train", integral_input=True, horizon=200)
    at_lo = slope_activity(PIController(kp=list(b.h_lo), ki=[1.0, 1.0], bias=[2.0, 0.0]), S, b, integral_input=True)
    assert (at_lo["at_h_lo_x"], at_lo["at_h_lo_f"], at_lo["at_h_hi_x"], at_lo["at_h_hi_f"]) == (1.0, 1.0, 0.0, 0.0)
    assert abs(at_lo["slope_f"] - b.h_lo[1]) < 1e-6
    hi_x = [b.h_hi[0], (b.h_lo[1] + b.h_hi[1]) / 2]  # x at its upper bound, f halfway
    mixed = slope_activity(PIController(kp=hi_x, ki=[1.0, 1.0], bias=[2.0, 0.0]), S, b, integral_input=True)
    assert (mixed["at_h_hi_x"], mixed["at_h_lo_x"], mixed["at_h_lo_f"], mixed["at_h_hi_f"]) == (1.0, 0.0, 0.0, 0.0)


def test_a_learned_integral_ratio_is_read_on_the_states_visited():
    """cppo_lam's lam is a parameter in the product with sigma: its slopes are read on visited_states' own
    (inference-mode) states, and sit inside their bounds (float32: to 1e-6)."""
    from peglab.algos.cppo_mean import build
    from peglab.cli import compose

    cfg = compose(["algo=cppo_lam", "net=16"])
    mean = build(cfg)
    S = visited_states(mean, cfg.env, n=4, seed=2, distribution="train", integral_input=True, horizon=60)
    act = slope_activity(mean, S, mean.bounds, integral_input=True)
    for c, name in enumerate(("x", "f")):
        assert mean.bounds.h_lo[c] * (1 - 1e-6) <= act[f"slope_{name}"] <= mean.bounds.h_hi[c] * (1 + 1e-6)
