"""terminal_constraint (the paper's V-D): PPO without the integral input (ppo) against PPO with it (ppo_tc) at
3x16, 3x32 and 3x64. Paper: about -1000 without the integral, about -100 with it, similar at every width."""

from __future__ import annotations

import math
from pathlib import Path

from peglab.aggregate import criteria
from peglab.aggregate.claims import WITHIN, Claims
from peglab.aggregate.criteria import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.plots import curves_figure
from peglab.aggregate.tables import estimate, final_returns

NAME = "terminal_constraint"
PAPER_SECTION = "V-D"  # the paper's section: the report walks the experiments in this order


def figures(pool: Pool, out: Path) -> list[Path]:
    arms = pool.arms(NAME)
    return curves_figure(pool, out, NAME, {"without the integral (ppo)": [a for a in arms if a.algo == "ppo"],
                                           "with the integral (ppo_tc)": [a for a in arms if a.algo == "ppo_tc"]})


def claims(pool: Pool, c: Claims) -> None:
    (variant,) = pool.variants
    arms = pool.arms(NAME)
    per_seed = {arm: final_returns(pool, arm) for arm in arms}
    finals = {arm: estimate(v) for arm, v in per_seed.items()}
    for arm in arms:
        target = -1000.0 if arm.algo == "ppo" else -100.0
        e = finals[arm]
        c.add(NAME, f"{arm.label}: final training return", paper=f"~{target:.0f}", ours=e,
              ok=criteria.within_factor(e, target, 2), needs=9000, criterion=WITHIN.format(2), episode=c.episodes,
              seeds=per_seed[arm])
    ppo_tc = [finals[a] for a in arms if a.algo == "ppo_tc" and finals[a].n]
    if len(ppo_tc) >= 2:  # a comparison of widths needs two of them
        vals = [e.value for e in ppo_tc]
        spread = max(vals) / min(vals) if min(vals) < 0 and max(vals) < 0 else math.inf
        c.add(NAME, "ppo_tc: similar return at 3x16, 3x32, 3x64", paper="similar",
              ours=f"{min(vals):.3g} .. {max(vals):.3g}", ok=1 / 2 <= spread <= 2, needs=9000, n=len(vals),
              criterion="widths within a factor 2", episode=c.episodes)
    ratios, judged = [], []
    for w in sorted({a.actor for a in arms}):
        a, b = finals.get(Arm("ppo", w, w, variant)), finals.get(Arm("ppo_tc", w, w, variant))
        if a and b and a.n and b.n:
            ratios.append(a.value / b.value)
            judged.append(criteria.ratio_at_least(a, b, 5))
    ratio_verdict = (None if not judged else NOT_REPRODUCED if NOT_REPRODUCED in judged
                     else REPRODUCED if set(judged) == {REPRODUCED} else INCONCLUSIVE)
    c.add(NAME, "the integral input improves the return ~10x (ppo / ppo_tc)", paper="~10x",
          ours=", ".join(f"{r:.2g}x" for r in ratios) or "n/a", ok=ratio_verdict, needs=9000, n=len(ratios),
          criterion=">= 5x at every width, from the intervals' least favourable ends (ppo's closest to 0 over "
          "ppo_tc's farthest); not: short of it even from the most favourable ends at some width; else "
          "inconclusive", episode=c.episodes)
