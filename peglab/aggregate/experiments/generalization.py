"""generalization (the paper's V-E-2): the stability cells' policies at `scale.generalization_episode` (paper:
5000) on the shifted distribution. Paper: PPO misses a threshold (|e_f| 0.1, |e_x| 0.01) on most trajectories,
with errors up to ~2.5 force / ~0.25 position; C-PPO on 8 of 8000."""

from __future__ import annotations

from pathlib import Path

from peglab import names
from peglab.aggregate import criteria
from peglab.aggregate.claims import Claims, within_factor_point
from peglab.aggregate.data import Pool
from peglab.aggregate.plots import generalization_figure
from peglab.aggregate.tables import FORCE_TOL, POSITION_TOL, arm_rows, estimate, seed_fraction

NAME = "generalization"
PAPER_SECTION = "V-E-2"  # the paper's section: the report walks the experiments in this order


def figures(pool: Pool, out: Path) -> list[Path]:
    return generalization_figure(pool, out, pool.arms(NAME))


def claims(pool: Pool, c: Claims) -> None:
    gen_ep = int(pool.scale.get("generalization_episode", 0))
    for arm in pool.arms(NAME):
        g = arm_rows(pool.general, arm) if not pool.general.empty else pool.general
        v = seed_fraction(g, lambda d: (d[names.FINAL_E_F] > FORCE_TOL) | (d[names.FINAL_E_X] > POSITION_TOL))
        miss = estimate(v, fraction=True)
        if arm.algo == "ppo_tc":
            c.add(NAME, "PPO: misses a threshold on most shifted trajectories", paper="most (> 50%, at 5000)",
                  ours=miss, ok=criteria.above(miss, 0.5), needs=5000,
                  criterion="the interval above 50% (reproduced), at or below it (not), else inconclusive",
                  episode=gen_ep, percent=True, seeds=v)
            if not g.empty:
                f_max, x_max = g[names.FINAL_E_F].max(), g[names.FINAL_E_X].max()
                c.add(NAME, "PPO: largest errors on the shifted distribution", paper="~2.5 force, ~0.25 position",
                      ours=f"{f_max:.3g} force, {x_max:.3g} position",
                      ok=within_factor_point(f_max, 2.5, 2) and within_factor_point(x_max, 0.25, 2), needs=5000,
                      n=g["seed"].nunique(), criterion="both within a factor 2", episode=gen_ep)
        elif arm.algo == "cppo":
            c.add(NAME, "C-PPO: misses a threshold on the shifted distribution",
                  paper="8 of 8000, at 5000 (0.1%; the paper prints 0.01%)", ours=miss,
                  ok=criteria.below(miss, 0.003), needs=5000,
                  criterion="the interval below 0.3%, 3x the paper's 8 of 8000 (reproduced), at or above it (not), "
                  "else inconclusive", episode=gen_ep, percent=True, seeds=v)
