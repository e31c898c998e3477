"""What one seed's learning curve did: collapsed, learned, learned unstably (torch-free; the overfitting claims).

The paper's claims on large networks (its V-E-3) are about the shape of a training curve: PPO at 3x256 "converges
up to -100 and suddenly collapsed at Episode 2000"; C-PPO at 3x512/3x512 "shows unstable learning curves", and
learns with a 3x32 critic. Each is judged here per seed, in numbers, on the smoothed training return:

- `smoothed`: per collector batch (the episodes a batch finishes end at the same frame, so they are one point),
  the mean training return of the episodes in the trailing window of `SMOOTH_EPISODES` episodes. The return is
  a cost (every reward is <= 0) that spans two orders of magnitude while a cell learns (~-9000 at the start,
  -100 ... -500 once it reaches its goals), so changes are judged as ratios of the cost -return, not differences.
- `collapse`: the smoothed cost, after its best had fallen to at most `LEARNED_RATIO` of the starting cost (the
  seed learned first), rises to at least `COLLAPSE_FACTOR` times that best and stays there for at least
  `COLLAPSE_HOLD` episodes. Why these: a 100-episode mean of a converged cell moves by a few percent between
  windows (the seeds' curves in docs/results/), so a doubling held for 250 episodes (~16 batches of fresh
  trajectories) is no noise; the paper's collapse (from ~-100) is larger than that.
- `drops`: the episodes where the smoothed cost rose to at least `DROP_FACTOR` times its best so far, each held
  for at least `DROP_HOLD` episodes before it came back within `RECOVER_FACTOR` of the best (one that has not come
  back by the curve's end counts if it was held that long). `unstable`: two drops or more, or a collapse.
- `learns` (`learned`): the seed's deterministic policy at the last evaluation mark costs at most
  `CONTROL_FACTOR` times the control arm's median (the 3x32 cells of the same sweep), and its fraction of test
  trajectories with final error > 0.2 is at most the control's highest seed's plus `CONTROL_MARGIN`.

tests/test_curve_rules.py checks each on synthetic curves whose answer is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

SMOOTH_EPISODES = 100
LEARNED_RATIO = 0.5
COLLAPSE_FACTOR = 2.0
COLLAPSE_HOLD = 250
DROP_FACTOR = 1.5
DROP_HOLD = 100
RECOVER_FACTOR = 1.25
CONTROL_FACTOR = 2.0
CONTROL_MARGIN = 0.01

COLLAPSE_RULE = (f"the {SMOOTH_EPISODES}-episode smoothed cost (-return), once its best is <= {LEARNED_RATIO:g} x "
                 f"the starting cost, rises to >= {COLLAPSE_FACTOR:g} x that best and stays there >= "
                 f"{COLLAPSE_HOLD} episodes")
UNSTABLE_RULE = (f">= 2 drops (smoothed cost >= {DROP_FACTOR:g} x its best so far for >= {DROP_HOLD} episodes, "
                 f"until back within {RECOVER_FACTOR:g} x), or a collapse")
LEARNS_RULE = (f"the last mark's deterministic cost <= {CONTROL_FACTOR:g} x the 3x32 control's median and its "
               f"fraction > 0.2 <= the control's highest + {100 * CONTROL_MARGIN:g} points")


def per_batch(rows: pd.DataFrame) -> pd.DataFrame:
    """One seed's per-episode training returns (curve rows: `iteration`, `episodes`, `value`) reduced to one point per
    collector batch, in time order: `episode` (the last episode the batch finished), `batch_mean` and `batch_std`
    (population spread) of its episodes' returns: what curve.csv's train_return_mean / _std rows hold, derived
    here so that cells written before those rows read the same."""
    if rows.empty:
        return pd.DataFrame(columns=["episode", "batch_mean", "batch_std"])
    batches = rows.groupby("iteration").agg(episode=("episodes", "max"), batch_mean=("value", "mean"),
                                            batch_std=("value", lambda v: float(np.std(v.to_numpy(float)))))
    return batches.sort_values("episode").reset_index(drop=True)


def smoothed(rows: pd.DataFrame, window: int = SMOOTH_EPISODES) -> pd.DataFrame:
    """One seed's training returns (curve rows: `iteration`, `episodes`, `value`), one point per collector batch:
    `episode`, `batch_mean`, `batch_std` (`per_batch`) and
    `smoothed` (the mean return of the episodes numbered in (episode - window, episode]), by episode."""
    if rows.empty:
        return pd.DataFrame(columns=["episode", "batch_mean", "batch_std", "smoothed"])
    per_episode = rows.sort_values("episodes")
    ep, ret = per_episode["episodes"].to_numpy(float), per_episode["value"].to_numpy(float)
    csum = np.concatenate([[0.0], np.cumsum(ret)])
    batches = per_batch(rows)
    hi = np.searchsorted(ep, batches["episode"].to_numpy(), side="right")
    lo = np.searchsorted(ep, batches["episode"].to_numpy() - window, side="right")
    return batches.assign(smoothed=(csum[hi] - csum[lo]) / (hi - lo))


@dataclass(frozen=True)
class CurveVerdict:
    """One seed's curve judged (the module docstring's rules); returns are the smoothed ones."""

    collapsed: bool | None  # None: a collapse under way when the curve ends, not yet held COLLAPSE_HOLD episodes
    onset: float  # the episode the collapse began (NaN: none)
    best: float  # the best smoothed return before the collapse (over the whole curve where none)
    best_episode: float
    start: float  # the first and last smoothed returns
    final: float
    drops: tuple[tuple[float, float], ...]  # (first, last) episode of each drop; last = the curve's end if open
    learned_first: bool  # the best cost reached <= LEARNED_RATIO x the starting cost
    episodes: float  # the last episode of the curve

    @property
    def unstable(self) -> bool:
        return len(self.drops) >= 2 or self.collapsed is True

    def text(self) -> str:
        """A short account: `collapsed at 2150 (best -180 at 1900, final -950)`, `learns (best ...)`."""
        if self.collapsed:
            head = f"collapsed at {self.onset:.0f}"
        elif self.collapsed is None:
            head = f"collapsing since {self.onset:.0f} (not yet held {COLLAPSE_HOLD})"
        else:
            head = "no collapse" if self.learned_first else f"not learned (best cost > {LEARNED_RATIO:g} x the start)"
        return (f"{head} (best {self.best:.0f} at {self.best_episode:.0f}, final {self.final:.0f}, "
                f"{len(self.drops)} drop{'s' if len(self.drops) != 1 else ''})")


def judge(curve: pd.DataFrame) -> CurveVerdict | None:
    """A seed's `smoothed` curve judged; None for an empty one."""
    if curve.empty:
        return None
    ep = curve["episode"].to_numpy(float)
    cost = np.maximum(-curve["smoothed"].to_numpy(float), 1e-12)  # every reward is <= 0
    best = np.minimum.accumulate(cost)
    learned = best <= LEARNED_RATIO * cost[0]
    collapsed, onset = False, math.nan
    for i in np.flatnonzero(learned & (cost >= COLLAPSE_FACTOR * best)):
        span = (ep >= ep[i]) & (ep <= ep[i] + COLLAPSE_HOLD)
        if not (cost[span] >= COLLAPSE_FACTOR * best[i]).all():
            continue
        if ep[-1] >= ep[i] + COLLAPSE_HOLD:
            collapsed, onset = True, ep[i]
        else:  # held up to the curve's end, too short to tell yet
            collapsed, onset = None, ep[i]
        break
    upto = np.searchsorted(ep, onset) if not math.isnan(onset) else len(ep) - 1
    b = int(np.argmin(cost[:upto + 1]))
    return CurveVerdict(collapsed, onset, -cost[b], ep[b], -cost[0], -cost[-1], drops(ep, cost, best),
                        bool(learned.any()), ep[-1])


def drops(ep: np.ndarray, cost: np.ndarray, best: np.ndarray) -> tuple[tuple[float, float], ...]:
    """The drops of a curve (module docstring), as (first, last) episodes."""
    out, start = [], None
    for i in range(len(ep)):
        if start is None:
            if cost[i] >= DROP_FACTOR * best[i]:
                start = i
        elif cost[i] <= RECOVER_FACTOR * best[start]:
            if ep[i] - ep[start] >= DROP_HOLD:
                out.append((ep[start], ep[i]))
            start = None
    if start is not None and ep[-1] - ep[start] >= DROP_HOLD:
        out.append((ep[start], ep[-1]))
    return tuple(out)


def learned(cost: float, frac_gt_02: float, control_costs: list[float], control_fracs: list[float]) -> bool | None:
    """The `learns` rule for one seed's last mark: its deterministic cost (-return) and failure fraction against
    the control arm's seeds at the same mark; None without a control."""
    if not control_costs or not control_fracs or math.isnan(cost) or math.isnan(frac_gt_02):
        return None
    return bool(cost <= CONTROL_FACTOR * float(np.median(control_costs))
                and frac_gt_02 <= max(control_fracs) + CONTROL_MARGIN)
