"""Audit a finished cell or a checkpoint: `peglab audit PATH [--mark M] [--samples N] [--distributions ...]`.

PATH is a cell folder (its latest checkpoint is audited, or the one at `--mark`) or a checkpoint file inside one.
Prints the audit's fractions (docs/protocol.md) for each distribution; `--json` prints them as JSON instead. Writes
nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from peglab.config import DISTRIBUTIONS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab audit", description=__doc__.splitlines()[0])
    ap.add_argument("path", type=Path, help="a cell folder or a checkpoint file")
    ap.add_argument("--mark", type=int, default=None, help="the checkpoint mark (episodes; default: the latest)")
    ap.add_argument("--samples", type=int, default=None, help="(mu, goal) draws (default: the cell's audit.samples)")
    ap.add_argument("--distributions", nargs="+", default=["train", "shifted"], choices=DISTRIBUTIONS)
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(argv)
    from peglab.jobs.evaluate import audit_cell
    from peglab.names import AUDIT_DOC, AUDIT_MEANINGS, AUDIT_METRICS, AUDIT_NAN

    try:
        result = audit_cell(args.path, mark=args.mark, samples=args.samples, distributions=args.distributions,
                            device=args.device)
    except ValueError as exc:
        print(f"peglab audit: error: {exc}", file=sys.stderr)
        return 2
    if args.json:  # strict JSON: a fraction with no draws to count (NaN) is null
        print(json.dumps({d: {k: None if v != v else v for k, v in fr.items()} for d, fr in result.items()},
                         indent=2, allow_nan=False))
    else:
        for dist, fr in result.items():
            print(f"{args.path} [{dist} distribution, n={fr['n']} (mu, goal) draws]")
            for m in (m for m in AUDIT_METRICS if m in fr):  # the task's own (the peg's: all)
                value = f"{100 * fr[m]:7.3f}%" if fr[m] == fr[m] else AUDIT_NAN.get(m, "n/a: no draws")
                print(f"  {m:<24} {value}  {AUDIT_MEANINGS[m]}")
        print(f"(how each is computed: {AUDIT_DOC})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
