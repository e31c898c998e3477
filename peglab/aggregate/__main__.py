"""`python -m peglab.aggregate FOLDER`: reduce what FOLDER holds to figures and the CSVs behind them.

For now: every landscape job folder under FOLDER (a folder with landscape_points.csv).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peglab import names
from peglab.aggregate.landscape import landscape_figure


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m peglab.aggregate", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        print(f"peglab.aggregate: error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    found = sorted(p.parent for p in args.folder.rglob(names.LANDSCAPE_POINTS_FILE))
    if not found:
        print(f"peglab.aggregate: nothing to aggregate under {args.folder}", file=sys.stderr)
        return 1
    for folder in found:
        try:
            for path in landscape_figure(folder):
                print(f"wrote {path}")
        except ValueError as exc:
            print(f"peglab.aggregate: error: {exc}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
