"""Estimates with intervals, by the project's statistics rules (numpy and pandas only; never imports torch).

- The training seed is the unit of replication. Across seeds, report the mean of the per-seed values with a 95%
  Student-t interval, n (the number of seeds) and the per-seed values themselves (`seed_mean`). Why t and not
  the percentile bootstrap: with the 2-5 seeds a sweep affords, the bootstrap's interval is the spread of the few
  values and covers the true mean far less often than it says. Measured on synthetic per-seed values (20 000
  samples per n for t, 4000 for the bootstrap; tests/test_stats.py checks it at n = 2..5): normal values, t
  94.9-95.2% at n = 2..5, bootstrap 51% / 72% / 82% / 85% at n = 2 / 3 / 4 / 5; uniform, t 92-94%, bootstrap
  48-84%; exponential (strongly skewed), t 88-91%, bootstrap 46-78%. The t interval is exact for normal values and
  the better of the two everywhere tested; its price is width (at n = 2 the half-width is 12.7 standard errors,
  which is what two seeds know). A fraction's interval is clipped to [0, 1] (`bounds`).
- Within one run, a fraction over N trajectories gets a Wilson score interval with n = N (`wilson`,
  `pooled_wilson`).
- Never bootstrap trajectories as if they were runs: a fraction across seeds is the bootstrap of the per-seed
  fractions (`bootstrap_mean(seed_fractions(...))`), not a Wilson interval over the pooled trajectories.
- A missing seed is never dropped silently: a NaN per-seed value is an error; the caller lists missing seeds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import pandas as pd

NAN = float("nan")


@dataclass(frozen=True)
class Estimate:
    """A point value with its interval [lo, hi] and n (seeds for a bootstrap, trajectories for Wilson).

    n = 0: value, lo and hi are NaN. A bootstrap over one seed gives lo = hi = value: one seed gives no interval.
    """

    value: float
    lo: float
    hi: float
    n: int

    def format(self, fmt: str = "{:.3g}", percent: bool = False) -> str:
        """`-812 [-950, -700] (n=5)`; percent=True: `0.85% [0.66%, 1.1%] (n=8000)`; `n/a (n=0)`;
        `-812 (n=1, no interval)` for one value with a degenerate interval."""
        if self.n == 0:
            return "n/a (n=0)"

        def f(x: float) -> str:
            return fmt.format(100 * x) + "%" if percent else fmt.format(x)

        if self.n == 1 and self.lo == self.hi == self.value:
            return f"{f(self.value)} (n=1, no interval)"
        return f"{f(self.value)} [{f(self.lo)}, {f(self.hi)}] (n={self.n})"


def _check_level(level: float) -> None:
    if not 0 < level < 1:
        raise ValueError(f"level must lie strictly between 0 and 1, got {level}")


def bootstrap_mean(values: Iterable[float] | pd.Series | np.ndarray, *, level: float = 0.95, n_boot: int = 10000,
                   seed: int = 0) -> Estimate:
    """Mean of per-seed values with a percentile bootstrap interval; n is the number of seeds.

    Deterministic for a given `seed`. A NaN value raises ValueError (a missing seed must be listed by the caller,
    not dropped). No values: n/a; one value: lo = hi = value (one seed gives no interval).
    """
    _check_level(level)
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    labels = values.index if isinstance(values, pd.Series) else None
    x = np.asarray(values if isinstance(values, pd.Series | np.ndarray) else list(values), dtype=float).ravel()
    nan = np.isnan(x)
    if nan.any():
        where = list(labels[nan]) if labels is not None else np.flatnonzero(nan).tolist()
        raise ValueError(f"a per-seed value is NaN (at {where}); list missing seeds instead of passing NaN")
    n = len(x)
    if n == 0:
        return Estimate(NAN, NAN, NAN, 0)
    # The mean lies in [min, max]; clipping removes rounding, so equal values give exactly that value.
    value = float(np.clip(np.mean(x), x.min(), x.max()))
    if n == 1:
        return Estimate(value, value, value, 1)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
    alpha = (1 - level) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    # Every resampled mean lies in [min, max] too: equal values give an exact, collapsed interval.
    lo, hi = (float(np.clip(v, x.min(), x.max())) for v in (lo, hi))
    return Estimate(value, lo, hi, n)


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b) by its continued fraction (modified Lentz; Numerical Recipes 6.4)."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    if x > (a + 1) / (a + b + 2):  # the fraction converges fast only below this: use the symmetry
        return 1.0 - _betainc(b, a, 1.0 - x)
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)) / a
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    f = d
    for m in range(1, 500):
        for num in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                    -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            f *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return front * f


def t_cdf(t: float, df: int) -> float:
    """P(T <= t) for Student's t with `df` degrees of freedom."""
    tail = 0.5 * _betainc(df / 2, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


@functools.lru_cache(maxsize=256)
def t_quantile(q: float, df: int) -> float:
    """The q-quantile of Student's t (bisection on `t_cdf`; 1e-10 relative): t_quantile(0.975, 1) = 12.706."""
    if not 0 < q < 1 or df < 1:
        raise ValueError(f"need 0 < q < 1 and df >= 1, got q={q}, df={df}")
    if q < 0.5:
        return -t_quantile(1 - q, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < q:
        hi *= 2
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if t_cdf(mid, df) < q else (lo, mid)
        if hi - lo <= 1e-10 * hi:
            break
    return (lo + hi) / 2


def _values(values) -> tuple[np.ndarray, list | None]:
    labels = list(values.index) if isinstance(values, pd.Series) else None
    x = np.asarray(values if isinstance(values, pd.Series | np.ndarray) else list(values), dtype=float).ravel()
    nan = np.isnan(x)
    if nan.any():
        where = [labels[i] for i in np.flatnonzero(nan)] if labels is not None else np.flatnonzero(nan).tolist()
        raise ValueError(f"a per-seed value is NaN (at {where}); list missing seeds instead of passing NaN")
    return x, labels


def seed_mean(values: Iterable[float] | pd.Series | np.ndarray, *, level: float = 0.95,
              bounds: tuple[float, float] | None = None) -> Estimate:
    """Mean of per-seed values with a Student-t interval (mean +- t_{n-1} s / sqrt(n)); n is the number of seeds.

    `bounds` (e.g. (0, 1) for a fraction) clips the interval. A NaN raises ValueError (list missing seeds
    instead); no values: n/a; one value: lo = hi = value (one seed gives no interval); equal values: a
    collapsed interval at that value.
    """
    _check_level(level)
    x, _ = _values(values)
    n = len(x)
    if n == 0:
        return Estimate(NAN, NAN, NAN, 0)
    value = float(np.clip(np.mean(x), x.min(), x.max()))
    if n == 1 or x.min() == x.max():
        return Estimate(value, value, value, n)
    half = t_quantile(1 - (1 - level) / 2, n - 1) * float(np.std(x, ddof=1)) / math.sqrt(n)
    lo, hi = value - half, value + half
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return Estimate(value, lo, hi, n)


def per_seed_text(values: pd.Series, fmt: str = "{:.4g}") -> str:
    """`0:-812;1:-790;2:-1020`: the per-seed values behind an estimate, seed:value, for CSVs."""
    return ";".join(f"{k}:{fmt.format(float(v))}" for k, v in values.items())


def wilson(k: int, n: int, *, level: float = 0.95) -> Estimate:
    """Wilson score interval for k successes of n (value = k / n); k = 0 gives lo = 0, k = n gives hi = 1."""
    _check_level(level)
    k, n = int(k), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return Estimate(NAN, NAN, NAN, 0)
    z = NormalDist().inv_cdf(1 - (1 - level) / 2)
    p = k / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, center - half)
    hi = 1.0 if k == n else min(1.0, center + half)
    return Estimate(p, lo, hi, n)


def _flags(df: pd.DataFrame, flag_col: str) -> pd.Series:
    """flag_col as bool; missing or non-boolean flags raise ValueError."""
    col = df[flag_col]
    if col.isna().any():
        raise ValueError(f"{flag_col} has missing values")
    if not (pd.api.types.is_bool_dtype(col) or col.isin([0, 1]).all()):
        raise ValueError(f"{flag_col} must hold booleans (or 0/1)")
    return col.astype(bool)


def seed_fractions(df: pd.DataFrame, *, seed_col: str, flag_col: str) -> pd.Series:
    """Per-seed fraction of True in flag_col, indexed by seed (sorted): the input to `bootstrap_mean` of a fraction
    across seeds."""
    flags = _flags(df, flag_col)
    return flags.groupby(df[seed_col]).mean().astype(float).rename(flag_col)


def pooled_wilson(df: pd.DataFrame, *, flag_col: str, level: float = 0.95) -> Estimate:
    """Wilson interval of the fraction of True in flag_col over all rows, for a single run.

    Across seeds, do not pool: use `bootstrap_mean(seed_fractions(df, seed_col=..., flag_col=...))`.
    """
    flags = _flags(df, flag_col)
    return wilson(int(flags.sum()), len(flags), level=level)


def dedupe_rows(df: pd.DataFrame, keys: str | Sequence[str]) -> pd.DataFrame:
    """One row per key tuple: the LAST one (a resumed run may have re-appended rows), placed where the key first
    appeared. Kept rows keep their index labels; NaN keys compare equal."""
    keys = [keys] if isinstance(keys, str) else list(keys)
    missing = [k for k in keys if k not in df.columns]
    if missing:
        raise KeyError(f"no key columns {missing} in the table")
    first_order = df.groupby(keys, sort=False, dropna=False).ngroup().to_numpy()
    last = ~df.duplicated(subset=keys, keep="last").to_numpy()
    kept = df[last]
    return kept.iloc[np.argsort(first_order[last], kind="stable")]


def paired_difference(before: pd.Series, after: pd.Series, *, level: float = 0.95) -> tuple[Estimate, pd.Series]:
    """The mean over seeds of after - before (each seed paired with itself) with its Student-t interval, and the
    per-seed differences. Both series are indexed by seed; a seed present in one only raises ValueError (list it
    instead: a difference needs both ends)."""
    if set(before.index) != set(after.index):
        raise ValueError(f"paired seeds differ: {sorted(before.index)} before, {sorted(after.index)} after")
    diff = (after - before.reindex(after.index)).sort_index()
    return seed_mean(diff.to_numpy(float), level=level), diff


def sign_test(differences: Iterable[float]) -> tuple[int, int, float]:
    """(positive, nonzero, p): the one-sided sign test that differences are more often positive than negative.

    Zeros are ties and drop out; p = P(X >= positive) for X ~ Binomial(nonzero, 1/2) (exact). With 5 seeds the
    smallest p is 1/32 = 0.031 (all five up); 4 of 5 gives 6/32 = 0.19. No nonzero difference: p = 1."""
    d = np.asarray(list(differences), dtype=float)
    pos, n = int((d > 0).sum()), int((d != 0).sum())
    p = sum(math.comb(n, k) for k in range(pos, n + 1)) / 2 ** n
    return pos, n, float(p)
