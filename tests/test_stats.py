"""peglab.aggregate.stats: Wilson intervals checked by hand, the seed bootstrap, formatting, per-seed fractions
and de-duplication of re-appended rows."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from peglab.aggregate.stats import (
    Estimate,
    bootstrap_mean,
    dedupe_rows,
    per_seed_text,
    pooled_wilson,
    seed_fractions,
    seed_mean,
    t_cdf,
    t_quantile,
    wilson,
)

# z for a 95% interval: the 0.975 normal quantile. Closed form, p = k/n:
#   center = (p + z^2/(2n)) / (1 + z^2/n),  half = z sqrt(p(1-p)/n + z^2/(4n^2)) / (1 + z^2/n)
Z = 1.959963984540054  # z^2 = 3.841459


def test_z_is_the_975_quantile():
    # The 95% interval at k = n/2 pins z: half-width * (1 + z^2/n) = z sqrt(1/(4n) + z^2/(4n^2)).
    e = wilson(50, 100)
    denom = 1 + Z * Z / 100
    assert (e.hi - e.lo) / 2 == pytest.approx(Z * math.sqrt(0.25 / 100 + Z * Z / 40000) / denom, rel=1e-12)


def test_wilson_k0_n10():
    # p = 0: center = (z^2/20) / (1 + z^2/10) = 0.192073 / 1.384146 = 0.138766;
    # half = z * (z/20) / 1.384146 = the same, so lo = 0 exactly and hi = 2 * 0.138766 = 0.277533.
    e = wilson(0, 10)
    assert e.value == 0.0 and e.n == 10
    assert e.lo == 0.0  # exactly, not a rounding residue
    assert e.hi == pytest.approx(0.27753, abs=5e-5)


def test_wilson_k5_n10():
    # center 0.5; half = z sqrt(0.25/10 + z^2/400) / (1 + z^2/10) = 1.959964 * sqrt(0.025 + 0.0096036) / 1.384146
    #   = 1.959964 * 0.186021 / 1.384146 = 0.263407 -> [0.236593, 0.763407]
    e = wilson(5, 10)
    assert e.value == 0.5
    assert e.lo == pytest.approx(0.23659, abs=5e-5)
    assert e.hi == pytest.approx(0.76341, abs=5e-5)


def test_wilson_k1_n8000():
    # p = 1.25e-4; z^2/n = 4.80182e-4, z^2/(2n) = 2.40091e-4; center = 3.65091e-4 / 1.000480 = 3.64916e-4;
    # p(1-p)/n = 1.56230e-8, z^2/(4n^2) = 1.50057e-8, sqrt(3.06287e-8) = 1.75011e-4;
    # half = 1.959964 * 1.75011e-4 / 1.000480 = 3.42850e-4 -> [2.2066e-5, 7.0777e-4]
    e = wilson(1, 8000)
    assert e.value == 1.25e-4 and e.n == 8000
    assert e.lo == pytest.approx(2.2066e-5, rel=1e-3)
    assert e.hi == pytest.approx(7.0777e-4, rel=1e-4)


def test_wilson_k10_n10_mirrors_k0():
    # By symmetry: [1 - 0.277533, 1] = [0.722467, 1], hi = 1 exactly.
    e = wilson(10, 10)
    assert e.value == 1.0
    assert e.hi == 1.0
    assert e.lo == pytest.approx(0.72247, abs=5e-5)


def test_wilson_level_and_bad_input():
    assert wilson(5, 10, level=0.99).lo < wilson(5, 10).lo  # a wider interval at a higher level
    e = wilson(0, 0)
    assert e.n == 0 and math.isnan(e.value) and math.isnan(e.lo) and math.isnan(e.hi)
    for k, n in ((11, 10), (-1, 10)):
        with pytest.raises(ValueError):
            wilson(k, n)
    with pytest.raises(ValueError):
        wilson(1, 10, level=1.0)


def test_bootstrap_1_to_5():
    e = bootstrap_mean([1, 2, 3, 4, 5])
    assert e.value == 3.0 and e.n == 5
    assert 1 <= e.lo < 3 < e.hi <= 5


def test_bootstrap_is_deterministic_per_seed():
    # Means of 5 integers lie on a grid of 0.2, so with 10000 resamples the quantiles rarely move; with 50 they do.
    a = bootstrap_mean([1, 2, 3, 4, 5], n_boot=50, seed=0)
    assert bootstrap_mean([1, 2, 3, 4, 5], n_boot=50, seed=0) == a
    assert bootstrap_mean([1, 2, 3, 4, 5], n_boot=50, seed=1) != a
    v = np.random.default_rng(123).normal(size=20)
    assert bootstrap_mean(v, seed=7) == bootstrap_mean(v, seed=7)
    assert bootstrap_mean(v, seed=7) != bootstrap_mean(v, seed=8)


def test_bootstrap_equal_values_collapse():
    e = bootstrap_mean([0.1] * 7)  # np.mean alone gives 0.09999999999999999 here
    assert (e.value, e.lo, e.hi, e.n) == (0.1, 0.1, 0.1, 7)


def test_bootstrap_two_values_hits_the_extremes():
    # Resampled means of [0, 10] are 0, 5, 10 with probabilities 1/4, 1/2, 1/4: the 2.5% and 97.5% quantiles
    # fall inside the 0 and 10 masses.
    e = bootstrap_mean([0, 10])
    assert (e.value, e.lo, e.hi, e.n) == (5.0, 0.0, 10.0, 2)


def test_bootstrap_nan_raises_and_names_the_seed():
    with pytest.raises(ValueError, match="NaN"):
        bootstrap_mean([1.0, float("nan"), 3.0])
    with pytest.raises(ValueError, match=r"\[42\]"):
        bootstrap_mean(pd.Series([1.0, float("nan")], index=[7, 42]))


def test_bootstrap_zero_and_one_seed():
    e = bootstrap_mean([])
    assert e.n == 0 and math.isnan(e.value) and math.isnan(e.lo) and math.isnan(e.hi)
    assert e.format() == "n/a (n=0)"
    one = bootstrap_mean([-812.0])
    assert (one.value, one.lo, one.hi, one.n) == (-812.0, -812.0, -812.0, 1)
    assert one.format() == "-812 (n=1, no interval)"


def test_estimate_format():
    assert Estimate(-812.0, -950.0, -700.0, 5).format() == "-812 [-950, -700] (n=5)"
    assert Estimate(0.0085, 0.0066, 0.011, 8000).format(percent=True) == "0.85% [0.66%, 1.1%] (n=8000)"
    assert Estimate(0.5, 0.25, 0.75, 10).format("{:.2f}") == "0.50 [0.25, 0.75] (n=10)"
    assert Estimate(float("nan"), float("nan"), float("nan"), 0).format(percent=True) == "n/a (n=0)"
    # n = 1 with a real interval (Wilson over one trajectory) keeps the interval.
    assert wilson(1, 1).format("{:.2f}") == "1.00 [0.21, 1.00] (n=1)"


def test_seed_fractions_and_pooled_wilson():
    # seed 3: 1/2, seed 1: 0/3, seed 2: 4/4 (rows interleaved, seeds not in order).
    df = pd.DataFrame({"seed": [3, 1, 2, 1, 3, 2, 2, 1, 2],
                       "flag": [True, False, True, False, False, True, True, False, True]})
    fr = seed_fractions(df, seed_col="seed", flag_col="flag")
    assert list(fr.index) == [1, 2, 3]
    assert list(fr) == [0.0, 1.0, 0.5]
    e = bootstrap_mean(fr)
    assert e.value == pytest.approx(0.5) and e.n == 3
    p = pooled_wilson(df, flag_col="flag")
    assert (p.value, p.n) == (5 / 9, 9)
    assert (p.lo, p.hi) == (wilson(5, 9).lo, wilson(5, 9).hi)
    with pytest.raises(ValueError, match="missing"):
        seed_fractions(df.assign(flag=[True, None] * 4 + [True]), seed_col="seed", flag_col="flag")
    with pytest.raises(ValueError, match="booleans"):
        pooled_wilson(df.assign(flag=[2] * 9), flag_col="flag")


def test_dedupe_rows_keeps_last_in_first_order():
    # A resumed run re-appended (seed 0, step 1) and (seed 0, step 2) with new values.
    df = pd.DataFrame({"seed": [0, 0, 1, 0, 0], "step": [1, 2, 1, 1, 2], "x": [10, 20, 30, 11, 21]})
    out = dedupe_rows(df, ["seed", "step"])
    assert out[["seed", "step", "x"]].values.tolist() == [[0, 1, 11], [0, 2, 21], [1, 1, 30]]
    single = dedupe_rows(pd.DataFrame({"k": ["b", "a", "b"], "x": [1, 2, 3]}), "k")
    assert single.values.tolist() == [["b", 3], ["a", 2]]
    with pytest.raises(KeyError):
        dedupe_rows(df, ["nope"])


def test_stats_does_not_import_torch():
    code = "import sys, peglab.aggregate.stats; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_t_quantiles_match_the_tables():
    # Student-t 97.5% quantiles (any statistics table) and the normal limit; the CDF inverts the quantile.
    for df, q in ((1, 12.7062), (2, 4.3027), (3, 3.1824), (4, 2.7764), (10, 2.2281), (30, 2.0423), (1000, 1.9623)):
        assert t_quantile(0.975, df) == pytest.approx(q, abs=5e-4)
    assert t_quantile(0.025, 4) == pytest.approx(-2.7764, abs=5e-4)
    assert t_cdf(t_quantile(0.9, 3), 3) == pytest.approx(0.9, abs=1e-9)
    assert t_cdf(0.0, 5) == 0.5


def test_seed_mean_hand_checked():
    # [1..5]: mean 3, s = sqrt(2.5) = 1.5811, se = 0.70711, t_{4, .975} = 2.7764: 3 +- 1.9632.
    e = seed_mean([1, 2, 3, 4, 5])
    assert (e.value, e.n) == (3.0, 5)
    assert e.lo == pytest.approx(1.0368, abs=1e-4) and e.hi == pytest.approx(4.9632, abs=1e-4)
    # Two seeds: mean 5, s = 7.0711, se = 5, t_{1, .975} = 12.706: [-58.5, 68.5]; as a fraction, clipped.
    two = seed_mean([0, 10])
    assert two.lo == pytest.approx(5 - 63.531, abs=1e-2) and two.hi == pytest.approx(5 + 63.531, abs=1e-2)
    frac = seed_mean([0.0, 0.01], bounds=(0.0, 1.0))
    assert frac.lo == 0.0 and frac.hi == pytest.approx(0.005 + 12.7062 * 0.005, abs=1e-5)
    assert seed_mean([0.1] * 3) == Estimate(0.1, 0.1, 0.1, 3)
    assert seed_mean([-812.0]) == Estimate(-812.0, -812.0, -812.0, 1)
    assert seed_mean([]).n == 0
    with pytest.raises(ValueError, match=r"\[42\]"):
        seed_mean(pd.Series([1.0, float("nan")], index=[7, 42]))
    assert per_seed_text(pd.Series([-812.0, 0.004], index=[0, 2])) == "0:-812;2:0.004"


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_seed_interval_coverage_at_small_n(n):
    """Why seed_mean uses Student-t: on synthetic per-seed values with a known mean, its 95% interval covers the
    mean ~95% of the time at n = 2..5 (normal values; the module docstring has the measured table), while the
    percentile bootstrap's covers it far less often (~51% at n = 2). 4000 samples: the coverage's standard error
    is 0.35 points, so the +-1.5-point band fails only if the interval is wrong."""
    rng = np.random.default_rng(100 + n)
    draws = rng.normal(-800.0, 150.0, size=(4000, n))
    t_cov = np.mean([(e := seed_mean(x)).lo <= -800.0 <= e.hi for x in draws])
    assert 0.935 <= t_cov <= 0.965, t_cov
    boot_cov = np.mean([(e := bootstrap_mean(x, n_boot=400, seed=i)).lo <= -800.0 <= e.hi
                        for i, x in enumerate(draws[:1000])])
    assert boot_cov < {2: 0.6, 3: 0.8, 4: 0.87, 5: 0.9}[n], boot_cov  # nominal 95%: the bootstrap undercovers
    skewed = rng.exponential(1.0, size=(4000, n))  # a skewed case: t stays the better of the two, near nominal
    assert np.mean([(e := seed_mean(x)).lo <= 1.0 <= e.hi for x in skewed]) >= 0.85


def test_paired_difference_by_hand():
    from peglab.aggregate.stats import paired_difference

    before = pd.Series({0: 0.1, 1: 0.2, 2: 0.3})
    after = pd.Series({2: 0.6, 0: 0.2, 1: 0.2})  # differences 0.1, 0, 0.3 (paired by seed, not by position)
    est, diff = paired_difference(before, after)
    assert diff.to_dict() == pytest.approx({0: 0.1, 1: 0.0, 2: 0.3})
    # mean 0.1333, s = 0.15275, se = 0.088192, t_{2, .975} = 4.302653: half 0.379460
    assert est.value == pytest.approx(0.133333, abs=1e-6)
    assert (est.lo, est.hi) == pytest.approx((0.133333 - 0.379460, 0.133333 + 0.379460), abs=1e-5)
    with pytest.raises(ValueError, match="paired seeds differ"):
        paired_difference(before, after.drop(2))


def test_sign_test_exact_binomial():
    from peglab.aggregate.stats import sign_test

    assert sign_test([1, 2, 3, 4, 5]) == (5, 5, 1 / 32)
    assert sign_test([1, 2, 3, 4, -5]) == (4, 5, 6 / 32)  # C(5,4) + C(5,5) = 6
    assert sign_test([1, 0, 0, -1]) == (1, 2, 3 / 4)  # ties drop out
    assert sign_test([0, 0]) == (0, 0, 1.0)
