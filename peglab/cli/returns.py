"""The return taken apart: `peglab returns FOLDER OUT [--mark M] [--trajectories N] [--distribution D]`.

Every cell at or below FOLDER (a sweep, a results folder, `peglab policies`' output) at mark M (default: each
cell's last; PI as built) on N test trajectories (the evaluation's draws for N; default 500) over the training
horizon: each trajectory's return as its error and action-change parts, in the first second and after, and its
settling times within 0.2 and 0.05 (peglab/evaluation/returns.py). Writes OUT/returns.csv (per trajectory),
OUT/returns_trace.csv (one typical trajectory per cell, whole), then OUT/returns_summary.csv, returns.md and
returns.png (per cell and per arm, with the seeds' spread); for a certified cell (C-PPO) OUT/activity.csv: where
its slopes sit against their bounds at each of its marks, on test and on training states
(peglab/evaluation/activity.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab returns", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a cell folder, or a folder of cells")
    ap.add_argument("out", type=Path, help="where the tables and the figure go")
    ap.add_argument("--mark", type=int, default=None, help="the checkpoint mark (default: each cell's last)")
    ap.add_argument("--trajectories", type=int, default=500, help="test trajectories per cell (default 500)")
    ap.add_argument("--distribution", default="train", choices=("train", "shifted"))
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    ap.add_argument("--threads", default="auto", help="torch threads, as the config key threads (default: auto)")
    args = ap.parse_args(argv)
    if args.trajectories < 1:
        ap.error(f"--trajectories={args.trajectories} is invalid: allowed values are integers >= 1")
    from peglab.aggregate.returns import returns_report
    from peglab.cli.sweep import find_cell_folders
    from peglab.jobs.returns import write_returns

    cells = find_cell_folders(args.folder) if args.folder.is_dir() else []
    if not cells:
        print(f"peglab returns: error: no cell folder at or below {args.folder}", file=sys.stderr)
        return 2
    try:
        written = [*write_returns(cells, args.out, mark=args.mark, n=args.trajectories,
                                  distribution=args.distribution, device=args.device, threads=args.threads),
                   *returns_report(args.out)]
    except ValueError as exc:
        print(f"peglab returns: error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
