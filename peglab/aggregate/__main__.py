"""`python -m peglab.aggregate FOLDER`: reduce what FOLDER holds to tables and figures.

- every cell under FOLDER is read and verified (checksums of its metrics tables); `FOLDER/cells.csv` lists each
  with its status (done, running, failed, interrupted, corrupt) and headline numbers; corrupt cells are named
  and left out of every number;
- `FOLDER/results.csv`: every done cell's results in one tidy table, one row per (cell, mark, distribution,
  metric) with algo, widths, seed, overrides and scale (peglab.aggregate.results): `pd.read_csv` gives them all;
- every sweep folder (outputs/<name>/<scale>) holding cells gets `report/`: the paper's four figures (PNG, PDF),
  the CSV behind each, claims.csv and report.md (peglab.aggregate.paper), from its done, verified cells;
  missing, failed and corrupt cells are listed there, never averaged over in silence; with `--partial`, the
  running and interrupted cells are read too, up to their last written row, and the report says so, cell by cell
  (a long sweep's report of the marks reached so far);
- a sweep folder's `knobs.csv` (`peglab knobs`: each trained policy's gains and biases per checkpoint mark) is
  drawn into its report when present;
- every landscape job folder (with landscape_points.csv) gets its figure and the CSV behind it.

Exit status: 0 when everything found is done and verified, 1 when some cells are unfinished or failed, 2 when
some are corrupt or nothing was found.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from peglab import names
from peglab.aggregate.cells import CORRUPT, Cell, cells_table, find_cells, status_counts
from peglab.aggregate.data import load_knobs, load_pool
from peglab.aggregate.landscape import landscape_figure
from peglab.aggregate.paper import write_paper
from peglab.aggregate.results import RESULTS_FILE, results_table
from peglab.store import atomic_write

REPORT_DIR = "report"  # under each sweep folder


def group_by_sweep(cells: list[Cell]) -> dict[Path, list[Cell]]:
    """Cells by the sweep folder they belong to (a generalization cell to the folder above generalization/)."""
    out: dict[Path, list[Cell]] = {}
    for c in cells:
        root = c.root.parent.parent if c.root.parent.name == names.GENERALIZATION_DIR else c.root.parent
        out.setdefault(root, []).append(c)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab aggregate", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--partial", action="store_true",
                    help="also read running and interrupted cells up to their last written row (unverified: no "
                         "checksum until a cell is done); the report names them and the episodes each reached")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        print(f"peglab.aggregate: error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    rc = 0
    cells = find_cells(args.folder)
    if cells:
        table = cells_table(cells)
        atomic_write(args.folder / names.CELLS_FILE, table.to_csv(index=False))
        try:
            atomic_write(args.folder / RESULTS_FILE, results_table(cells).to_csv(index=False))
        except (ValueError, OSError, KeyError, pd.errors.ParserError) as exc:
            print(f"peglab.aggregate: error: {args.folder / RESULTS_FILE}: {exc}", file=sys.stderr)
            rc = 2
        counts = status_counts(cells)
        print(f"{len(cells)} cells: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
        for c in cells:
            if c.status != names.DONE:
                print(f"  {c.status:<11} {c.root}" + (f": {c.problem}" if c.problem else ""))
        print(f"wrote {args.folder / names.CELLS_FILE}\nwrote {args.folder / RESULTS_FILE}")
        if counts.get(CORRUPT):
            rc = 2
        elif set(counts) != {names.DONE}:
            rc = max(rc, 1)
        for root, members in sorted(group_by_sweep(cells).items()):
            try:
                pool = load_pool(members, partial=args.partial)
                load_knobs(pool, root / names.KNOBS_FILE)
            except (ValueError, OSError, pd.errors.ParserError) as exc:
                print(f"peglab.aggregate: error: {root}: {exc}", file=sys.stderr)
                rc = 2
                continue
            if pool.curve.empty and pool.general.empty and pool.pi_eval.empty:
                continue
            out = root / REPORT_DIR
            out.mkdir(exist_ok=True)
            for path in write_paper(pool, out):
                print(f"wrote {path}")
    landscapes = sorted(p.parent for p in args.folder.rglob(names.LANDSCAPE_POINTS_FILE))
    for folder in landscapes:
        try:
            for path in landscape_figure(folder):
                print(f"wrote {path}")
        except ValueError as exc:
            print(f"peglab.aggregate: error: {exc}", file=sys.stderr)
            rc = 2
    if not cells and not landscapes:
        print(f"peglab.aggregate: nothing to aggregate under {args.folder}", file=sys.stderr)
        return 2
    return rc


if __name__ == "__main__":
    sys.exit(main())
