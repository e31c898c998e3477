"""Each training seed's outcome: did its deterministic policy reach the goal, or stop at a box edge (torch-free).

A PPO seed can end training holding the peg at the edge of the position box (the plant clips u_x to
`env.u_x_clip`) instead of touching at the goal: its test trajectories then fail almost all at once, and a mean
over seeds is mostly that one seed. The report counts such seeds per arm and states every claim over all seeds
and, labelled, over the seeds that reached the goal.

Criterion, at each seed's last evaluation mark on the training distribution:
- `reached the goal`: final error > FAIL_THRESHOLD on at most FAIL_SHARE of its test trajectories;
- `stopped at a box edge`: more than that fail, and most failing trajectories (> EDGE_SHARE) end with x at an
  edge: |e_x| within EDGE_TOL of x_d - lo or hi - x_d (x = x_d - e_x, the box [lo, hi] from the cell's config);
- `failed elsewhere`: more than FAIL_SHARE fail, not at an edge.
"""

from __future__ import annotations

import pandas as pd

from peglab import names
from peglab.evaluation.confusion import EDGE_TOL, box_edge

FAIL_THRESHOLD, FAIL_SHARE, EDGE_SHARE = 0.4, 0.5, 0.5
REACHED, EDGE, ELSEWHERE = "reached the goal", "stopped at a box edge", "failed elsewhere"
OUTCOMES = (REACHED, EDGE, ELSEWHERE)
CRITERION = (f"at the seed's last mark (train distribution): final error > {FAIL_THRESHOLD} on <= {FAIL_SHARE:.0%} "
             f"of its test trajectories: {REACHED}; else {EDGE} when > {EDGE_SHARE:.0%} of the failing ones end "
             f"with x within {EDGE_TOL} of an edge of env.u_x_clip, else {ELSEWHERE}")
DEFAULT_BOX = (1.0, 3.0)  # conf/env/peg.yaml's u_x_clip, for cells whose config does not say
COLUMNS = ["algo", "actor", "critic", "variant", "seed", "mark", "frac_gt_0.4", "at_edge", "outcome"]


def _box(config: dict) -> tuple[float, float]:
    lo, hi = (config.get("env") or {}).get("u_x_clip") or DEFAULT_BOX
    return float(lo), float(hi)


def at_edge(rows: pd.DataFrame, box: tuple[float, float]) -> pd.Series:
    """Per trajectory: does its x end at an edge of the box (from x_d and the final |e_x|)?"""
    return box_edge(rows, box)


def classify(rows: pd.DataFrame, box: tuple[float, float]) -> tuple[str, float, float]:
    """(outcome, failing share, share of the failing trajectories at an edge) of one seed's evaluation rows."""
    failing = rows[rows[names.FINAL_ERROR] > FAIL_THRESHOLD]
    share = len(failing) / len(rows)
    edge = float(at_edge(failing, box).mean()) if len(failing) else 0.0
    if share <= FAIL_SHARE:
        return REACHED, share, edge
    return (EDGE if edge > EDGE_SHARE else ELSEWHERE), share, edge


def seed_outcomes(eval_rows: pd.DataFrame, configs: dict[str, dict]) -> pd.DataFrame:
    """One row per training cell (algo, actor, critic, variant, seed): its outcome at its last mark. `configs`
    maps a cell folder (the rows' `cell` column) to its config, for the box."""
    if eval_rows.empty:
        return pd.DataFrame(columns=COLUMNS)
    ev = eval_rows[eval_rows[names.DISTRIBUTION] == "train"]
    rows = []
    for (algo, actor, critic, variant, seed), g in ev.groupby(["algo", "actor", "critic", "variant", "seed"]):
        mark = int(g[names.EVAL_MARK].max())
        last = g[g[names.EVAL_MARK] == mark]
        outcome, share, edge = classify(last, _box(configs.get(str(last["cell"].iloc[0]), {})))
        rows.append({"algo": algo, "actor": int(actor), "critic": int(critic), "variant": variant, "seed": seed,
                     "mark": mark, "frac_gt_0.4": share, "at_edge": edge, "outcome": outcome})
    return pd.DataFrame(rows, columns=COLUMNS)
