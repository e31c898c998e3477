"""The claims' criteria, written so that noise alone cannot pass them (torch-free).

A claim compares ours with the paper's number. Ours is an estimate over seeds with a 95% interval
(`stats.seed_mean`), so a criterion on the point value passes or fails by chance whenever the interval straddles
its threshold: "the fraction grows" judged as "the mean at the last mark above the first" passes half the time on
pure noise (tests/test_criteria.py measures it). Every criterion here therefore judges the interval:

- `reproduced`: the whole interval satisfies the claim;
- `not reproduced`: the whole interval contradicts it;
- `inconclusive`: the interval holds values on both sides (more seeds, or trajectories, would decide).

An interval of one seed collapses to its value (one seed gives no interval), so n = 1 is judged on the point; the
report prints n beside every estimate. Each function returns one of the three verdicts, or None when there is no
data. tests/test_criteria.py checks each on synthetic data whose answer is known, at the project's 3-5 seeds.
"""

from __future__ import annotations

import pandas as pd

from peglab.aggregate.stats import Estimate, paired_difference, sign_test

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE = "reproduced", "not reproduced", "inconclusive"


def interval_within(est: Estimate, lo: float, hi: float) -> str | None:
    """The claim "ours lies in [lo, hi]": reproduced when the interval lies inside, not when it lies outside."""
    if est.n == 0:
        return None
    if lo <= est.lo and est.hi <= hi:
        return REPRODUCED
    if est.hi < lo or est.lo > hi:
        return NOT_REPRODUCED
    return INCONCLUSIVE


def within_factor(est: Estimate, target: float, factor: float) -> str | None:
    """The claim "ours is within `factor` of the paper's `target`" (same sign): [target / f, target f] ordered."""
    a, b = sorted((target / factor, target * factor))
    return interval_within(est, a, b)


def above(est: Estimate, threshold: float) -> str | None:
    """The claim "ours > threshold"."""
    if est.n == 0:
        return None
    return REPRODUCED if est.lo > threshold else NOT_REPRODUCED if est.hi <= threshold else INCONCLUSIVE


def below(est: Estimate, threshold: float) -> str | None:
    """The claim "ours < threshold"."""
    if est.n == 0:
        return None
    return REPRODUCED if est.hi < threshold else NOT_REPRODUCED if est.lo >= threshold else INCONCLUSIVE


GROWS = ("the seeds' paired differences (last mark - first mark): their mean's 95% t interval above 0 "
         "(reproduced), below 0 (not), else inconclusive; the sign count and its one-sided p beside it")


def grows(first: pd.Series, last: pd.Series) -> tuple[str | None, Estimate, tuple[int, int, float]]:
    """The claim "the quantity grows from the first mark to the last", per seed (each seed its own pair): the
    verdict, the mean difference with its interval, and the sign test (positive, nonzero, p)."""
    if first.empty or last.empty:
        return None, Estimate(float("nan"), float("nan"), float("nan"), 0), (0, 0, 1.0)
    est, diff = paired_difference(first, last)
    verdict = REPRODUCED if est.lo > 0 else NOT_REPRODUCED if est.hi < 0 else INCONCLUSIVE
    if est.n == 1:  # one seed: no interval on a difference; the sign alone is not evidence
        verdict = INCONCLUSIVE
    return verdict, est, sign_test(diff.to_numpy())


def ratio_at_least(num: Estimate, den: Estimate, factor: float) -> str | None:
    """The claim "num / den >= factor" for two negative means (returns: ppo's over ppo_tc's): reproduced when even
    the least favourable ends of the intervals give the ratio (num closest to 0 over den farthest from it), not
    when even the most favourable ends fall short; both intervals must lie below 0 for the ratio to be read."""
    if num.n == 0 or den.n == 0:
        return None
    if num.hi >= 0 or den.hi >= 0:
        return INCONCLUSIVE
    worst, best = num.hi / den.lo, num.lo / den.hi
    return REPRODUCED if worst >= factor else NOT_REPRODUCED if best < factor else INCONCLUSIVE
