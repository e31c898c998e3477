"""The audit's per-trajectory predictions against the rollouts, per point (cell, mark, distribution) and pooled per
arm: the report's and the arms report's confusion matrices (the counting itself: peglab.evaluation.confusion).
"""

from __future__ import annotations

import pandas as pd

from peglab import names
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.tables import pct
from peglab.evaluation.confusion import COLUMNS, COUNTS, THRESHOLDS, confusion, has_predictions

KEYS = ["source", "arm", "seed", names.EVAL_MARK, names.DISTRIBUTION]
CONFUSION_COLUMNS = [*KEYS, *COLUMNS]
CONFUSION_CSV = "confusion.csv"


def confusion_table(pool: Pool) -> pd.DataFrame:
    """Per point (source, arm, seed, mark, distribution) and threshold, over the eval rows with predictions."""
    rows = []
    groups = ["algo", "actor", "critic", "variant", "seed", names.EVAL_MARK, names.DISTRIBUTION]
    for source, ev in {"training": pool.eval, "generalization": pool.general, names.PI_SOURCE: pool.pi_eval}.items():
        if ev.empty or not has_predictions(ev).any():
            continue
        for (algo, actor, critic, variant, seed, mark, dist), g in ev[has_predictions(ev)].groupby(groups):
            arm = names.PI_SOURCE if source == names.PI_SOURCE else Arm(algo, int(actor), int(critic), variant).label
            point = {"source": source, "arm": arm, "seed": seed, names.EVAL_MARK: int(mark), names.DISTRIBUTION: dist}
            rows.extend({**point, **confusion(g, thr)} for thr in THRESHOLDS)
    return pd.DataFrame(rows, columns=CONFUSION_COLUMNS)


def confusion_summary(table: pd.DataFrame) -> list[dict]:
    """The table pooled per (source, arm, distribution, threshold): one markdown row each."""
    rows = []
    if table.empty:
        return rows
    for (source, arm, dist, thr), g in table.groupby(["source", "arm", names.DISTRIBUTION, "threshold"], sort=False):
        s = g[COUNTS + ["box_edge_failures", "box_edge_predicted"]].sum()
        tp, fp, fn = int(s["tp"]), int(s["fp"]), int(s["fn"])
        kinds = ", ".join(f"{cls} {int(g[f'{cls}_predicted'].sum())}/{int(g[f'{cls}_failures'].sum())}"
                          for cls in names.FAILURE_CLASSES if g[f"{cls}_failures"].sum())
        local = sum(int(g[f"{cls}_failures"].sum()) for cls in names.FAILURE_CLASSES)
        local_hit = sum(int(g[f"{cls}_predicted"].sum()) for cls in names.FAILURE_CLASSES)
        rows.append({"rollouts from": source, "arm": arm, "distribution": dist, "error >": thr,
                     "points": len(g), "TP": tp, "FP": fp, "FN": fn, "TN": int(s["tn"]),
                     "FP whose rollout oscillates": int(g["fp_oscillating"].sum()),
                     "precision": pct(tp / (tp + fp)) if tp + fp else "n/a",
                     "recall": pct(tp / (tp + fn)) if tp + fn else "n/a",
                     "recall, local failures": pct(local_hit / local) if local else "n/a",
                     "predicted / measured, per kind": kinds or "no local failures",
                     "box edge (predicted / measured)":
                         f"{int(s['box_edge_predicted'])}/{int(s['box_edge_failures'])}"})
    return rows
