"""What a cell returns to a Hydra sweeper that optimises (`hydra/sweeper=optuna`): the config key `objective`.

One number of the cell's own tables: `train_return_last_10pct` (its summary's mean training return over the last
10% of episodes), or a curve.csv metric of the last evaluation mark, `<metric>/<distribution>`: `eval_return`
(the deterministic return over the first train_horizon steps; maximise), `frac_final_error_gt_0.4` or `_0.2`
(minimise). A replicate group returns the mean over its seeds. Torch-free: validation imports it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from peglab import names

AT_LAST_MARK = (names.EVAL_RETURN, names.FRAC_ERR_GT_04, names.FRAC_ERR_GT_02)


def allowed(distributions: Sequence[str]) -> list[str]:
    return [names.TRAIN_RETURN_LAST, *(f"{m}/{d}" for m in AT_LAST_MARK for d in distributions)]


def check(objective: str, distributions: Sequence[str]) -> None:
    """ValueError naming the key unless `objective` is a number the cell will have."""
    if objective not in allowed(distributions):
        raise ValueError(f"config key 'objective' = {objective!r} is invalid: allowed values are "
                         f"{', '.join(allowed(distributions))} (scale.eval_distributions sets the distributions)")


def cell_value(cell_dir: Path, objective: str) -> float:
    """The objective of one cell folder from its tables (NaN where the cell has none: not finished, or failed)."""
    from peglab.cells.store import CellFiles

    files = CellFiles(cell_dir)
    if not files.done.exists():
        return math.nan
    if objective == names.TRAIN_RETURN_LAST:
        value = files.read_summary().get(names.TRAIN_RETURN_LAST)
        return math.nan if value is None else float(value)
    rows = [r for r in files.curve.read() if r["metric"] == objective]
    return float(max(rows, key=lambda r: int(r["episodes"]))["value"]) if rows else math.nan


def value(cell_dirs: Sequence[Path], objective: str) -> float:
    """The mean objective over a job's cells (one, or each seed's of a replicate group)."""
    values = [cell_value(d, objective) for d in cell_dirs]
    return sum(values) / len(values) if values else math.nan
