"""overfitting (the paper's V-E-3): PPO (ppo_tc) and C-PPO at 3x32 ... 3x512 and 3x512/3x32. Paper: PPO collapses
from 3x256 on (after rising to ~-100, near episode 2000); C-PPO is unstable at 3x512/3x512 but learns with a
3x32 critic; PPO fails there too."""

from __future__ import annotations

from pathlib import Path

from peglab.aggregate.claims import Claims
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.plots import curves_figure
from peglab.aggregate.tables import binned_curve

NAME = "overfitting"
SECTION = "V-E-3"  # the paper's section: the report walks the experiments in this order
COLLAPSE = "collapse: last curve bin below peak - 0.5 abs(peak) (binned mean over seeds)"


def figures(pool: Pool, out: Path) -> list[Path]:
    arms = pool.arms(NAME)
    return curves_figure(pool, out, NAME, {"PPO (ppo_tc)": [a for a in arms if a.algo == "ppo_tc"],
                                           "C-PPO": [a for a in arms if a.algo == "cppo"]})


def collapsed(pool: Pool, arm: Arm) -> tuple[bool | None, str, int]:
    c = binned_curve(pool, arm)
    if c.empty:
        return None, "n/a", 0
    peak, final = c["mean"].max(), c["mean"].iloc[-1]
    return final < peak - 0.5 * abs(peak), f"peak {peak:.3g}, final {final:.3g}", int(c["n"].min())


def claims(pool: Pool, c: Claims) -> None:
    (variant,) = pool.variants
    for arm, expect, text in ((Arm("ppo_tc", 256, 256, variant), True, "PPO 3x256 collapses (after rising to ~-100)"),
                              (Arm("ppo_tc", 512, 512, variant), True, "PPO 3x512 collapses"),
                              (Arm("cppo", 512, 512, variant), True, "C-PPO 3x512/3x512 is unstable (collapses)"),
                              (Arm("cppo", 256, 256, variant), False, "C-PPO 3x256 learns (no collapse)"),
                              (Arm("cppo", 512, 32, variant), False, "C-PPO 3x512/3x32 learns (no collapse)"),
                              (Arm("ppo_tc", 512, 32, variant), True, "PPO 3x512/3x32 fails (collapses)")):
        ok, ours, n = collapsed(pool, arm)
        if ok is None and NAME not in pool.scale.get("presets", [NAME]):
            ours = "preset not run at this scale (scale.presets)"
        c.add(NAME, text, paper="collapses" if expect else "learns", ours=ours,
              ok=None if ok is None else ok == expect, needs=3000, n=n, criterion=COLLAPSE, episode=c.episodes)
