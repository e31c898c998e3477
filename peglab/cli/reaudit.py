"""Re-audit done cells in place: `peglab reaudit FOLDER [--device D]`.

Every done cell at or below FOLDER gets today's stability audit at the marks it was evaluated at, and each of its
test trajectories today's prediction, from its checkpoints and its eval rows' own (mu, goal), with no rollout
(peglab/jobs/reaudit.py says what is kept and what is redone); then `peglab aggregate` reports them. A cell that
is not done, or whose checkpoint is gone, is named and left as it is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab reaudit", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a cell folder, or a folder of cells (a sweep, a results folder)")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    args = ap.parse_args(argv)
    import logging

    from peglab.cells.store import CellBusy
    from peglab.cli.sweep import find_cell_folders
    from peglab.jobs.reaudit import reaudit_cell

    logging.basicConfig(level=logging.INFO, format="%(message)s")  # each cell's line as it is done (stderr)
    cells = find_cell_folders(args.folder) if args.folder.is_dir() else []
    if not cells:
        print(f"peglab reaudit: error: no cell folder at or below {args.folder}", file=sys.stderr)
        return 2
    skipped = 0
    for cell in cells:
        try:
            done = reaudit_cell(cell, device=args.device)
        except (ValueError, FileNotFoundError, CellBusy) as exc:
            print(f"peglab reaudit: skipped {cell}: {exc}", file=sys.stderr)
            skipped += 1
            continue
        print(f"{cell}: {done['eval_rows']} eval rows, {done['points']} (mark, distribution) points re-audited")
    print(f"peglab reaudit: {len(cells) - skipped} of {len(cells)} cells re-audited"
          + (f", {skipped} skipped (above)" if skipped else ""))
    return 1 if skipped == len(cells) else 0


if __name__ == "__main__":
    raise SystemExit(main())
