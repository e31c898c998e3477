"""`python -m peglab.aggregate FOLDER`: reduce what FOLDER holds to tables and figures.

- every cell under FOLDER is read and verified (checksums of its metrics tables); `FOLDER/cells.csv` lists each
  with its status (done, running, failed, interrupted, corrupt) and headline numbers; corrupt cells are named
  and left out of every number;
- `FOLDER/results.csv`: every done cell's results in one tidy table, one row per (cell, mark, distribution,
  metric) with algo, widths, seed, overrides and scale (peglab.aggregate.results): `pd.read_csv` gives them all;
- every sweep folder (outputs/<name>/<scale>) holding cells gets `report/`: for a preset sweep the paper's four
  figures (PNG, PDF), the CSV behind each, claims.csv and report.md (peglab.aggregate.paper), from its done,
  verified preset cells; for any other sweep, and for the extra arms of a preset sweep, arms.md, arms.csv,
  arms_seeds.csv and arms.png: its arms compared (peglab.aggregate.arms; which is which: peglab.aggregate.sweep_kind);
  missing, failed and corrupt cells are listed there, never averaged over in silence; with `--partial`, the
  running and interrupted cells are read too, up to their last written row, and the report says so, cell by cell
  (a long sweep's report of the marks reached so far);
- a sweep folder's `knobs.csv` (`peglab knobs`: each trained policy's gains and biases per checkpoint mark) is
  drawn into its report when present;
- every landscape job folder (with landscape_points.csv) gets its figure and the CSV behind it.

Exit status: 0 when everything found is done and verified, 1 when some cells are unfinished or failed, 2 when
some are corrupt, a report could not be made (a preset folder whose cells differ in their scale gets its arms
report only), or nothing was found.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import pandas as pd

from peglab import names
from peglab.aggregate.arms import paper_note, pointer_report, write_arms
from peglab.aggregate.cells import CORRUPT, Cell, cells_table, find_cells, status_counts
from peglab.aggregate.data import MixedScale, Pool, load_knobs, load_pool
from peglab.aggregate.experiments import EXPERIMENTS
from peglab.aggregate.landscape import landscape_figure
from peglab.aggregate.paper import CLAIMS_FILE, write_paper
from peglab.aggregate.results import RESULTS_FILE, results_table
from peglab.aggregate.sweep_kind import Split, split_sweep
from peglab.aggregate.tables import AUDIT_CSV
from peglab.cells.store import atomic_write

REPORT_DIR = "report"  # under each sweep folder


def group_by_sweep(cells: list[Cell]) -> dict[Path, list[Cell]]:
    """Cells by the sweep folder they belong to (a generalization cell to the folder above generalization/)."""
    out: dict[Path, list[Cell]] = {}
    for c in cells:
        root = c.root.parent.parent if c.root.parent.name == names.GENERALIZATION_DIR else c.root.parent
        out.setdefault(root, []).append(c)
    return out


def write_reports(out: Path, split: Split, pool: Pool | None, arms_pool: Pool | None) -> list[Path]:
    """A sweep folder's report/ (peglab.aggregate.sweep_kind says which): the paper's over its preset cells, arms.md
    over its trained arms, or both; nothing while neither has a done cell."""
    paper = pool is not None and not (pool.curve.empty and pool.general.empty and pool.pi_eval.empty)
    arms = arms_pool is not None and not (arms_pool.curve.empty and arms_pool.eval.empty)
    if not (paper or arms):
        return []
    out.mkdir(exist_ok=True)
    written = write_arms(arms_pool, out, split) if arms else []
    if paper:
        return written + write_paper(pool, out, paper_note() if arms else "")
    stale = [CLAIMS_FILE, AUDIT_CSV, *(f"{e}.csv" for e in EXPERIMENTS)]
    return [*written, pointer_report(out, split, stale)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab aggregate", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--partial", action="store_true",
                    help="also read running and interrupted cells up to their last written row (unverified: no "
                         "checksum until a cell is done); the report names them and the episodes each reached")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        print(f"peglab aggregate: error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    rc = 0
    cells = find_cells(args.folder)
    if cells:
        table = cells_table(cells)
        atomic_write(args.folder / names.CELLS_FILE, table.to_csv(index=False))
        try:
            atomic_write(args.folder / RESULTS_FILE, results_table(cells).to_csv(index=False))
        except (ValueError, OSError, KeyError, pd.errors.ParserError) as exc:
            print(f"peglab aggregate: error: {args.folder / RESULTS_FILE}: {exc}", file=sys.stderr)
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
            split = split_sweep(root, members)
            try:
                pool = None
                if split.preset:
                    try:
                        pool = load_pool(split.paper, partial=args.partial)
                    except MixedScale as exc:  # no claims of cells run at two budgets: their arms still compared
                        print(f"peglab aggregate: error: {root}: {exc}", file=sys.stderr)
                        rc = 2
                        split = dataclasses.replace(split, refused=str(exc))
                    else:
                        load_knobs(pool, root / names.KNOBS_FILE)
                arms_pool = load_pool(members, partial=args.partial, mixed_scale=True) if split.arms else None
            except (ValueError, OSError, pd.errors.ParserError) as exc:
                print(f"peglab aggregate: error: {root}: {exc}", file=sys.stderr)
                rc = 2
                continue
            for path in write_reports(root / REPORT_DIR, split, pool, arms_pool):
                print(f"wrote {path}")
    landscapes = sorted(p.parent for p in args.folder.rglob(names.LANDSCAPE_POINTS_FILE))
    for folder in landscapes:
        try:
            for path in landscape_figure(folder):
                print(f"wrote {path}")
        except ValueError as exc:
            print(f"peglab aggregate: error: {exc}", file=sys.stderr)
            rc = 2
    if not cells and not landscapes:
        print(f"peglab aggregate: nothing to aggregate under {args.folder}", file=sys.stderr)
        return 2
    return rc


if __name__ == "__main__":
    sys.exit(main())
