"""peglab.aggregate.criteria on synthetic data whose answer is known: noise alone must not pass a claim.

Each "rate" below is measured over REPS synthetic sweeps of 5 (or 3) seeds drawn from a fixed generator, so the
numbers are the same on every run; the bounds leave room for the Monte Carlo error of REPS draws (~1% at 5%).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from peglab.aggregate.criteria import (
    INCONCLUSIVE,
    NOT_REPRODUCED,
    REPRODUCED,
    above,
    below,
    grows,
    interval_within,
    ratio_at_least,
    within_factor,
)
from peglab.aggregate.stats import Estimate, seed_mean

REPS = 2000
TRAJ = 8000  # test trajectories per seed and mark, as at scale=paper


def _fractions(rng, p_seed: np.ndarray) -> pd.Series:
    """Each seed's measured fraction: a binomial draw of TRAJ trajectories at its own true rate."""
    return pd.Series(rng.binomial(TRAJ, p_seed) / TRAJ, index=range(len(p_seed)))


def _seed_rates(rng, n: int, centre: float) -> np.ndarray:
    """True per-seed failure rates: seeds differ (log-normal spread, a factor ~2), as trained policies do."""
    return np.clip(centre * rng.lognormal(0.0, 0.7, n), 0, 1)


def test_grows_is_not_passed_by_noise():
    rng = np.random.default_rng(0)
    old = new = 0
    for _ in range(REPS):
        rates = _seed_rates(rng, 5, 0.003)  # the same policy quality at both marks: no growth at all
        first, last = _fractions(rng, rates), _fractions(rng, _seed_rates(rng, 5, 0.003))
        old += last.mean() > first.mean()  # the criterion this replaces
        verdict, _, _ = grows(first, last)
        new += verdict == REPRODUCED
    assert 0.4 < old / REPS < 0.6  # noise passes "the mean at the last mark above the first" about half the time
    assert new / REPS <= 0.05  # the paired interval's lower end above 0: ~2.5% by construction


def test_grows_finds_real_growth_at_five_seeds():
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(REPS):
        rates = _seed_rates(rng, 5, 0.002)
        first, last = _fractions(rng, rates), _fractions(rng, rates * 4)  # every seed's rate quadruples
        verdict, est, (pos, nonzero, p) = grows(first, last)
        hits += verdict == REPRODUCED
        assert est.n == 5 and pos <= nonzero <= 5 and 0 < p <= 1
    assert hits / REPS >= 0.7  # measured 76.5% (1530 of 2000): the power 5 seeds of this spread give


def test_grows_by_hand_and_edge_cases():
    first = pd.Series({0: 0.001, 1: 0.002, 2: 0.0})
    verdict, est, sign = grows(first, pd.Series({0: 0.003, 1: 0.004, 2: 0.002}))  # +0.002 each: s = 0
    assert verdict == REPRODUCED and est.value == pytest.approx(0.002) and sign == (3, 3, 1 / 8)
    verdict, _, _ = grows(first, pd.Series({0: 0.0, 1: 0.004, 2: 0.0}))  # -0.001, +0.002, 0: straddles 0
    assert verdict == INCONCLUSIVE
    verdict, _, _ = grows(first, first - 0.0005)
    assert verdict == NOT_REPRODUCED
    assert grows(pd.Series({0: 0.1}), pd.Series({0: 0.5}))[0] == INCONCLUSIVE  # one seed is no evidence
    assert grows(pd.Series(dtype=float), pd.Series(dtype=float))[0] is None


def test_within_factor_judges_the_interval():
    target = 0.0085  # the paper's 0.85% at 9000
    rng = np.random.default_rng(2)
    on_target_rejected = far_accepted = 0
    for _ in range(REPS):
        ours = seed_mean(_fractions(rng, _seed_rates(rng, 5, target)), bounds=(0, 1))
        on_target_rejected += within_factor(ours, target, 3) == NOT_REPRODUCED
        far = seed_mean(_fractions(rng, _seed_rates(rng, 5, 10 * target)), bounds=(0, 1))
        far_accepted += within_factor(far, target, 3) == REPRODUCED
    assert on_target_rejected / REPS <= 0.05  # the truth is the paper's: rarely called a miss
    assert far_accepted / REPS == 0  # ten times the paper's never passes
    # by hand: [0.003, 0.02] lies inside [0.00283, 0.0255]; [0.03, 0.05] outside; [0.01, 0.03] across the edge
    assert within_factor(Estimate(0.01, 0.003, 0.02, 5), target, 3) == REPRODUCED
    assert within_factor(Estimate(0.04, 0.03, 0.05, 5), target, 3) == NOT_REPRODUCED
    assert within_factor(Estimate(0.02, 0.01, 0.03, 5), target, 3) == INCONCLUSIVE
    assert within_factor(Estimate(-90, -150, -60, 5), -100, 2) == REPRODUCED  # negative targets order the band
    assert within_factor(Estimate(float("nan"), float("nan"), float("nan"), 0), -100, 2) is None


def test_above_and_below_on_noise_at_the_threshold():
    rng = np.random.default_rng(3)
    passed_above = passed_below = 0
    for _ in range(REPS):
        ours = seed_mean(rng.normal(0.5, 0.2, 3), bounds=(0, 1))  # the truth sits on the threshold
        passed_above += above(ours, 0.5) == REPRODUCED
        passed_below += below(ours, 0.5) == REPRODUCED
    assert passed_above / REPS <= 0.05 and passed_below / REPS <= 0.05
    assert above(Estimate(0.7, 0.6, 0.8, 5), 0.5) == REPRODUCED
    assert above(Estimate(0.3, 0.2, 0.5, 5), 0.5) == NOT_REPRODUCED
    assert below(Estimate(0.0, 0.0, 0.0, 5), 0.001) == REPRODUCED  # five seeds, every one exactly 0
    assert below(Estimate(0.002, 0.0, 0.005, 5), 0.001) == INCONCLUSIVE
    assert interval_within(Estimate(0.5, 0.5, 0.5, 1), 0.4, 0.6) == REPRODUCED  # one seed: its point


def test_ratio_at_least_uses_the_least_favourable_ends():
    ppo, ppo_tc = Estimate(-1000, -1200, -800, 5), Estimate(-100, -120, -80, 5)
    assert ratio_at_least(ppo, ppo_tc, 5) == REPRODUCED  # worst case -800 / -120 = 6.7
    assert ratio_at_least(ppo, Estimate(-150, -200, -100, 5), 5) == INCONCLUSIVE  # worst 4.0, best 12
    assert ratio_at_least(Estimate(-300, -350, -250, 5), ppo_tc, 5) == NOT_REPRODUCED  # best 350 / 80 = 4.4
    assert ratio_at_least(ppo, Estimate(-100, -200, 50, 5), 5) == INCONCLUSIVE  # an interval reaching above 0
