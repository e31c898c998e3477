"""A test trajectory's predicted final error against its measured one: the confusion counts of a set of eval rows.

Every eval row written since the per-trajectory audit carries the predicted final error (the closed loop's own
equilibrium for that trajectory's (mu, goal): peglab.stability.equilibrium) beside the measured one. Per threshold:
true and false positives and negatives ("positive": error above the threshold), precision and recall, and the
recall per kind of measured failure (its tail's class: oscillating, drifting, stuck). A failure that ended on the
command box's edge (`box_edge`) failed for a global reason, the trajectory pinned against the box far from the goal,
which a local analysis of the goal's neighbourhood cannot see: those are counted apart, and `recall_local` is the
recall over the other failures; `fp_oscillating` counts the false positives whose own tail oscillates (they did not
settle: an oscillation whose final window sits under the threshold). Pandas only: `peglab evaluate` and the
aggregator (peglab.aggregate.confusion) both count with it.
"""

from __future__ import annotations

import pandas as pd

from peglab import names

THRESHOLDS = (0.2, 0.4)
COUNTS = ["tp", "fp", "fn", "tn"]
COLUMNS = ["threshold", *COUNTS, "fp_oscillating", "precision", "recall", "recall_local", "box_edge_failures",
           "box_edge_predicted",
           *(f"{cls}_{what}" for cls in names.FAILURE_CLASSES for what in ("failures", "predicted"))]
BOX_EDGE = "box_edge"  # the eval rows' derived column: the trajectory ended on an edge of the command box
EDGE_TOL = 0.02  # how near an edge counts as on it (a pinned position sits on its bound to ~1e-7)


def box_edge(rows: pd.DataFrame, u_x_clip, u_z_clip=None) -> pd.Series:
    """Per trajectory: did it end on an edge of the command box? x from x_d and the final |e_x| (x = x_d - e_x, so
    rows written before the final position was kept are read the same); z from the final position where written
    and `u_z_clip` is given."""
    if rows.empty:
        return pd.Series(False, index=rows.index, dtype=bool)
    lo, hi = (float(v) for v in u_x_clip)
    ex = rows[names.FINAL_E_X].astype(float)
    edge = ((ex - (rows["x_d"].astype(float) - lo)).abs() < EDGE_TOL) | \
        ((ex - (hi - rows["x_d"].astype(float))).abs() < EDGE_TOL)
    if u_z_clip is not None and names.FINAL_Z in rows:
        z = pd.to_numeric(rows[names.FINAL_Z], errors="coerce")
        edge |= ((z - float(u_z_clip[0])).abs() < EDGE_TOL) | ((z - float(u_z_clip[1])).abs() < EDGE_TOL)
    return edge.fillna(False).astype(bool)


def has_predictions(ev: pd.DataFrame) -> pd.Series:
    """Rows that carry the per-trajectory prediction (eval.csv rows written before it have none)."""
    if names.PRED_ERROR not in ev:
        return pd.Series(False, index=ev.index)
    return pd.to_numeric(ev[names.PRED_ERROR], errors="coerce").notna()


def confusion(g: pd.DataFrame, threshold: float) -> dict:
    """The confusion counts, precision and recall of one group of eval rows (with predictions) at `threshold`."""
    measured = g[names.FINAL_ERROR].astype(float) > threshold
    predicted = pd.to_numeric(g[names.PRED_ERROR], errors="coerce").astype(float) > threshold
    edge = g[BOX_EDGE] if BOX_EDGE in g else pd.Series(False, index=g.index)
    tp, fp = int((predicted & measured).sum()), int((predicted & ~measured).sum())
    fn, tn = int((~predicted & measured).sum()), int((~predicted & ~measured).sum())
    local = measured & ~edge
    # a false positive whose own tail oscillates did not settle: an oscillation whose final window sits under the
    # threshold (a limit cycle's size is not what the local analysis says; that it does not settle is)
    fp_osc = int((predicted & ~measured & (g[names.FAILURE_CLASS] == names.FAILURE_CLASSES[0])).sum())
    row = {"threshold": threshold, "tp": tp, "fp": fp, "fn": fn, "tn": tn, "fp_oscillating": fp_osc,
           "precision": tp / (tp + fp) if tp + fp else float("nan"),
           "recall": tp / (tp + fn) if tp + fn else float("nan"),
           "recall_local": float((predicted & local).sum()) / int(local.sum()) if local.any() else float("nan"),
           "box_edge_failures": int((measured & edge).sum()),
           "box_edge_predicted": int((predicted & measured & edge).sum())}
    for cls in names.FAILURE_CLASSES:
        kind = local & (g[names.FAILURE_CLASS] == cls)
        row[f"{cls}_failures"], row[f"{cls}_predicted"] = int(kind.sum()), int((kind & predicted).sum())
    return row


def confusions(rows: pd.DataFrame, u_x_clip: list[float] | None, u_z_clip: list[float] | None) -> pd.DataFrame:
    """One row per threshold over the eval rows of one policy (`Evaluation.confusion`); empty without predictions.
    `u_x_clip` None: a task with no position box (no failure ends on its edge)."""
    rows = rows[has_predictions(rows)]
    if rows.empty:
        return pd.DataFrame(columns=COLUMNS)
    edge = box_edge(rows, u_x_clip, u_z_clip) if u_x_clip is not None else pd.Series(False, index=rows.index)
    rows = rows.assign(**{BOX_EDGE: edge})
    return pd.DataFrame([confusion(rows, thr) for thr in THRESHOLDS], columns=COLUMNS)
