"""A claim of the paper beside ours, and the collector each experiment adds its claims to (torch-free).

A `Claim` row holds the paper's number, ours (mean [95% interval] (n)), the episode ours was measured at, the
criterion and the verdict. The verdict comes from a criterion in `criteria` (reproduced / not reproduced /
inconclusive: it judges the interval, never the point), or from the budget: `not run at this scale` when the
scale ends before the episode the paper reports the claim at (ours is still shown, at our last mark), `not
reached yet` when an unfinished sweep read with --partial has not got there, `no data` when its cells are missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pandas as pd

from peglab.aggregate.criteria import NOT_REPRODUCED, REPRODUCED
from peglab.aggregate.data import Pool
from peglab.aggregate.stats import Estimate, per_seed_text

NOT_RUN, NOT_YET, NO_DATA = "not run at this scale", "not reached yet", "no data"
WITHIN = ("the interval inside [paper / {0}, paper x {0}] (reproduced), outside it (not reproduced), else "
          "inconclusive")


@dataclass
class Claim:
    experiment: str
    claim: str
    paper: str
    ours: str
    verdict: str
    criterion: str
    value: float = math.nan  # ours as numbers (NaN where ours is a text, e.g. a ratio list or failure counts)
    lo: float = math.nan
    hi: float = math.nan
    n: int = 0  # seeds (an interval over seeds), failures or widths: what the verdict rests on
    per_seed: str = ""  # the per-seed values behind `value`, seed:value;... (empty where ours is not per seed)
    episode: int = 0  # the training episode ours was measured at (a final return: the last episodes up to this)


def verdict(ok: bool | str | None, needs_episodes: int, episodes: int, n: int, scale_episodes: int = 0) -> str:
    """`ok`: a criteria verdict (reproduced / not reproduced / inconclusive), a bool for a criterion without an
    interval (an exact count), or None for no data. `episodes`: what the cells reached (an unfinished sweep read
    with --partial: `not reached yet` where the scale would get there)."""
    if episodes < needs_episodes:
        return NOT_YET if scale_episodes >= needs_episodes else NOT_RUN
    if n == 0 or ok is None:
        return NO_DATA
    if isinstance(ok, str):
        return ok
    return REPRODUCED if ok else NOT_REPRODUCED


def within_factor_point(value: float, target: float, factor: float) -> bool:
    """A point within a factor of a target: for single numbers that have no interval (a maximum over trajectories)."""
    return value * target > 0 and 1 / factor <= value / target <= factor


@dataclass
class Claims:
    """The claims of one pool (one variant), in the order they are added."""

    pool: Pool
    rows: list[Claim] = field(default_factory=list)

    @property
    def episodes(self) -> int:
        return self.pool.episodes

    def add(self, experiment: str, claim: str, *, paper: str, ours: Estimate | str, ok: bool | str | None,
            needs: int, criterion: str, episode: int, n: int | None = None, percent: bool = False,
            seeds: pd.Series | None = None, reached: int | None = None) -> None:
        """`ours`: an Estimate (its numbers go to the value/lo/hi/n columns too) or a text; `ok`: the criterion's
        verdict; `needs`: the training episodes the paper's claim is made at; `n`: what the verdict rests on
        (an Estimate's own n by default); `seeds`: the per-seed values behind ours; `episode`: where ours was
        measured; `reached`: the episodes the claim's own cells reached, where they are not the whole pool's (an arm
        of a partial sweep done while others run)."""
        n = ours.n if n is None and isinstance(ours, Estimate) else int(n or 0)
        v = verdict(ok, needs, self.episodes if reached is None else reached, n,
                    int(self.pool.scale.get("episodes", 0)))
        per_seed = per_seed_text(seeds) if seeds is not None and len(seeds) else ""
        if isinstance(ours, Estimate):
            self.rows.append(Claim(experiment, claim, paper, ours.format(percent=percent), v, criterion,
                                   float(ours.value), float(ours.lo), float(ours.hi), int(ours.n), per_seed,
                                   int(episode)))
        else:
            self.rows.append(Claim(experiment, claim, paper, ours, v, criterion, n=n, per_seed=per_seed,
                                   episode=int(episode)))

    def note(self, experiment: str, claim: str, *, paper: str, ours: str, verdict: str, criterion: str,
             episode: int) -> None:
        """A claim whose verdict is already decided (e.g. no evaluation at the paper's mark)."""
        self.rows.append(Claim(experiment, claim, paper, ours, verdict, criterion, episode=episode))
