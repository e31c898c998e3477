"""The overfitting claims' curve rules (peglab.aggregate.curve_rules) on synthetic curves whose answer is known."""

import math

import numpy as np
import pandas as pd
import pytest

from peglab.aggregate import curve_rules as learning


def rows(cost_of_episode, episodes=3000, per_batch=16, noise=0.05, seed=0) -> pd.DataFrame:
    """Curve rows as a cell writes them: `per_batch` episodes end in each batch (one iteration), each with the
    return -cost(episode) times lognormal noise (a few percent, as a converged cell's episodes vary)."""
    rng = np.random.default_rng(seed)
    ep = np.arange(1, episodes + 1)
    cost = np.array([cost_of_episode(e) for e in ep]) * np.exp(noise * rng.standard_normal(episodes))
    return pd.DataFrame({"iteration": (ep - 1) // per_batch, "episodes": ep, "value": -cost})


def learn(e, start=9000.0, floor=150.0, rate=300.0):
    return floor + (start - floor) * math.exp(-e / rate)


def judge(cost_of_episode, **kw):
    return learning.judge(learning.smoothed(rows(cost_of_episode, **kw)))


def test_smoothed_is_one_point_per_batch_and_the_trailing_window_mean():
    r = pd.DataFrame({"iteration": [0, 0, 1, 1, 2, 2], "episodes": [1, 2, 3, 4, 5, 6],
                      "value": [-10.0, -20.0, -30.0, -40.0, -50.0, -60.0]})
    s = learning.smoothed(r, window=4)
    assert s["episode"].tolist() == [2, 4, 6]
    assert s["batch_mean"].tolist() == [-15.0, -35.0, -55.0]
    assert s["smoothed"].tolist() == [-15.0, -25.0, -45.0]  # (3..6] at 6: -30 -40 -50 -60 over 4


def test_a_curve_that_learns_and_stays_neither_collapses_nor_drops():
    v = judge(learn)
    assert v.collapsed is False and v.learned_first and v.drops == () and not v.unstable
    assert v.best == pytest.approx(-150, rel=0.05) and v.final == pytest.approx(-150, rel=0.05)


def test_a_rise_then_a_held_fall_is_a_collapse_at_its_onset():
    v = judge(lambda e: learn(e) if e < 2000 else 150 + 850 * min(1.0, (e - 2000) / 50))  # -150 -> -1000 at 2000
    assert v.collapsed is True and v.unstable
    assert 2000 <= v.onset <= 2100
    assert v.best == pytest.approx(-learn(2000), rel=0.05) and v.best_episode <= 2000
    assert "collapsed at" in v.text()


def test_a_fall_too_short_or_too_small_is_no_collapse():
    dip = judge(lambda e: 600 if 2000 <= e < 2150 else learn(e))  # 4x the cost, but only 150 episodes
    assert dip.collapsed is False and len(dip.drops) == 1 and not dip.unstable
    small = judge(lambda e: learn(e) * (1.6 if e >= 2000 else 1.0))  # held, but 1.6x < COLLAPSE_FACTOR
    assert small.collapsed is False


def test_a_curve_that_never_learned_cannot_collapse():
    v = judge(lambda e: 9000 - e * 0.5 + (4000 if e > 2000 else 0))  # never below half its start
    assert v.collapsed is False and not v.learned_first and "not learned" in v.text()


def test_a_fall_at_the_end_not_yet_held_is_pending():
    v = judge(lambda e: learn(e) if e < 2900 else 1000, episodes=3000)
    assert v.collapsed is None and 2900 <= v.onset <= 2950 and "not yet held" in v.text()


def test_repeated_drops_are_unstable_learning():
    dips = [(1500, 1700), (2000, 2200), (2500, 2700)]
    v = judge(lambda e: 400 if any(a <= e < b for a, b in dips) else learn(e))
    assert v.collapsed is False and len(v.drops) == 3 and v.unstable


def test_noise_alone_makes_no_drop_over_many_seeds():
    for seed in range(20):
        v = judge(learn, noise=0.3, seed=seed)  # 30% per-episode noise, far more than a converged cell's
        assert v.collapsed is False and v.drops == (), seed


def test_learns_is_read_against_the_control():
    control_costs, control_fracs = [200.0, 240.0, 300.0], [0.0, 0.002, 0.004]
    assert learning.learned(450.0, 0.01, control_costs, control_fracs) is True  # 450 <= 2 x 240; 1% <= 1.4%
    assert learning.learned(500.0, 0.0, control_costs, control_fracs) is False  # cost above 2 x the median
    assert learning.learned(200.0, 0.02, control_costs, control_fracs) is False  # failures above 0.4% + 1 point
    assert learning.learned(200.0, 0.0, [], []) is None
