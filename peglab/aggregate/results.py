"""One tidy table of every result under a folder: `results.csv`, one row per (cell, mark, distribution, metric).

    import pandas as pd
    df = pd.read_csv("outputs/paper/quick/results.csv", keep_default_na=False, na_values=[""])

Each row carries the cell's algo, widths, seed, identity overrides (`overrides`, '' for the defaults; the same
string as cells.csv) and scale, so any sweep's results load in one line and group by any of them. Metrics:

- per evaluation mark and distribution, from eval.csv: every metric of `peglab.aggregate.metrics.EVAL_METRICS`
  (the fractions of test trajectories with final error above each threshold, the mean deterministic return over
  the first train_horizon steps, `eval_return`, and over the whole test horizon, the mean final error and its
  channels, and any metric added there); `n` = trajectories;
- per audit mark and distribution, from audit.csv: each audit fraction (`audit/<metric>`), `n` = its samples;
- per training cell, from curve.csv: the mean training return over the last 10% of episodes
  (`train_return_last_10pct`, mark = the cell's episodes, distribution = train), `n` = episodes averaged.

Only done, verified cells are read (peglab.aggregate.cells); rows a resumed run wrote twice count once. An empty
folder still gives the header.
"""

from __future__ import annotations

import pandas as pd

from peglab import names
from peglab.aggregate.cells import Cell
from peglab.aggregate.data import _read
from peglab.aggregate.metrics import evaluate
from peglab.aggregate.stats import dedupe_rows

RESULTS_FILE = "results.csv"
ID_COLUMNS = ("cell", "algo", "net_actor", "net_critic", "seed", "overrides", "scale", "job")
RESULT_COLUMNS = (*ID_COLUMNS, "mark", "distribution", "metric", "value", "n")


def _eval_rows(ev: pd.DataFrame) -> list[tuple]:
    rows = []
    for (mark, dist), g in ev.groupby([names.EVAL_MARK, names.DISTRIBUTION], sort=True):
        rows += [(int(mark), dist, m, v, len(g)) for m, v in evaluate(g).items()]
    return rows


def cell_results(cell: Cell) -> list[tuple]:
    """(mark, distribution, metric, value, n) rows of one done cell."""
    rows: list[tuple] = []
    ev = _read(cell.root / names.EVAL_FILE)
    if not ev.empty:
        rows += _eval_rows(dedupe_rows(ev, [names.EVAL_MARK, names.DISTRIBUTION, names.TRAJ]))
    au = _read(cell.root / names.AUDIT_FILE) if (cell.root / names.AUDIT_FILE).exists() else pd.DataFrame()
    if not au.empty:
        au = dedupe_rows(au, [names.EVAL_MARK, names.DISTRIBUTION, "metric"])
        rows += [(int(r[names.EVAL_MARK]), r[names.DISTRIBUTION], f"audit/{r['metric']}", float(r["value"]),
                  int(r["n"])) for _, r in au.iterrows()]
    cu = _read(cell.root / names.CURVE_FILE) if (cell.root / names.CURVE_FILE).exists() else pd.DataFrame()
    if not cu.empty:
        ret = dedupe_rows(cu[cu["metric"] == names.TRAIN_RETURN], ["episodes"]).sort_values("episodes")
        if len(ret):
            k = names.tenth(len(ret))
            rows.append((int(ret["episodes"].max()), "train", names.TRAIN_RETURN_LAST,
                         float(ret["value"].iloc[-k:].mean()), k))
    return rows


def results_table(cells: list[Cell]) -> pd.DataFrame:
    """Every done cell's results, long format, in RESULT_COLUMNS order."""
    out = []
    for c in cells:
        if c.status != names.DONE:
            continue
        cfg = c.config
        ids = (str(c.root), cfg["algo"]["name"], cfg["net"]["actor"], cfg["net"]["critic"], cfg["seed"],
               c.overrides, cfg.get("scale", {}).get("name"), cfg.get("job"))
        out += [(*ids, *r) for r in cell_results(c)]
    return pd.DataFrame(out, columns=list(RESULT_COLUMNS))
