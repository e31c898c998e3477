"""The metrics of a policy's test trajectories at one mark, as a registry (torch-free): `EVAL_METRICS`, name ->
`Metric` (what it is; how it is computed from one cell's eval.csv rows of one mark and distribution).

`results.csv` holds every metric per cell, mark and distribution (peglab.aggregate.results), and the report's
"Metrics" table shows each per arm at its last mark (median over seeds, their range). A new metric is one entry
here (docs/architecture.md); the test that pins its value by hand is the second file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pandas as pd

from peglab import names
from peglab.aggregate.data import Pool
from peglab.envs import TASKS
from peglab.schema.presets import Arm


@dataclass(frozen=True)
class Metric:
    name: str
    doc: str  # one line for the report
    of: Callable[[pd.DataFrame], float]  # one cell's rows of one mark and distribution -> the value
    fraction: bool = False  # a share of trajectories: shown as a percentage
    needs: str | None = None  # an eval.csv column only some tasks have: the metric exists for their cells only


def _above(threshold: float) -> Callable[[pd.DataFrame], float]:
    return lambda g: float((g[names.FINAL_ERROR] > threshold).mean())


def _mean(column: str) -> Callable[[pd.DataFrame], float]:
    return lambda g: float(g[column].mean())


EVAL_METRICS: dict[str, Metric] = {m.name: m for m in (
    *(Metric(name, f"share of test trajectories with final error > {thr}", _above(thr), fraction=True)
      for name, thr in names.ERROR_THRESHOLDS.items()),
    Metric(names.EVAL_RETURN, "deterministic return over the first train_horizon steps (a training episode's)",
           _mean(names.RETURN_TRAIN_HORIZON)),
    Metric("eval_return_test_horizon", "deterministic return over the whole test horizon", _mean(names.RETURN)),
    Metric("mean_" + names.FINAL_ERROR, "mean final error", _mean(names.FINAL_ERROR)),
    *(Metric("mean_" + names.final_error(c), f"mean final |e_{c}| ({meaning})", _mean(names.final_error(c)),
             needs=names.final_error(c))
      for c, meaning in dict(p for t in TASKS.values() for p in zip(t.channels, t.meanings, strict=True)).items()),
)}


def evaluate(rows: pd.DataFrame) -> dict[str, float]:
    """Every metric of one cell's rows of one mark and distribution (those of its task's columns)."""
    return {name: m.of(rows) for name, m in EVAL_METRICS.items() if m.needs is None or m.needs in rows}


def _cell(v: float, fraction: bool) -> str:
    return f"{100 * v:.2f}%" if fraction else f"{v:.4g}"


def metrics_rows(pool: Pool) -> list[dict]:
    """Per trained arm and distribution at the arm's last evaluation mark: each metric's median over seeds and
    the seeds' range, `median [min, max]`; a metric of another task's columns reads n/a."""
    ev = pool.eval
    if ev.empty:
        return []
    rows, shown = [], set()
    for (algo, actor, critic, variant), arm_ev in ev.groupby(["algo", "actor", "critic", "variant"], sort=False):
        mark = int(arm_ev[names.EVAL_MARK].max())
        last = arm_ev[arm_ev[names.EVAL_MARK] == mark]
        for dist, g in last.groupby(names.DISTRIBUTION, sort=True):
            per_seed = pd.DataFrame([evaluate(s) for _, s in g.groupby("seed")])
            row = {"arm": Arm(algo, int(actor), int(critic), variant).label, "distribution": dist, "mark": mark,
                   "seeds": len(per_seed)}
            for name, m in EVAL_METRICS.items():
                if name in per_seed:
                    col = per_seed[name]
                    row[name] = (f"{_cell(col.median(), m.fraction)} [{_cell(col.min(), m.fraction)}, "
                                 f"{_cell(col.max(), m.fraction)}]")
                    shown.add(name)
            rows.append(row)
    keys = [k for k in rows[0] if k not in EVAL_METRICS] + [n for n in EVAL_METRICS if n in shown]
    return [{k: r.get(k, "n/a") for k in keys} for r in rows]


def metrics_doc(rows: list[dict]) -> str:
    """What each metric column of `metrics_rows`' table means."""
    return "; ".join(f"`{name}`: {m.doc}" for name, m in EVAL_METRICS.items() if not rows or name in rows[0])
