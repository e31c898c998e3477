"""Evaluate a cell's policy: `peglab evaluate CELL [--mark M] [--distribution train|shifted] [--trajectories N]`.

The evaluation protocol (the deterministic policy on N test trajectories, its final errors and return, and the
stability audit) on a cell folder's checkpoint at mark M (default: its latest). The rows go to
`CELL/evaluations/<distribution>-ep<M>-n<N>/` (eval.csv, audit.csv, summary.json); the cell's own tables are not
touched; an evaluation already there of the same checkpoint, size and audit draws is read, not redone (`--force`
redoes it). Prints its expected cost first, its progress while it runs, then a summary.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peglab.config import DISTRIBUTIONS


def format_evaluation(ev) -> str:
    from peglab import names

    source = f"checkpoint {Path(ev.checkpoint).name}" if ev.checkpoint else "the policy as built: not trained"
    lines = [f"peglab evaluate: {ev.path.parent.parent} at episode {ev.mark} ({source}), {ev.distribution} "
             f"distribution, {ev.trajectories} test trajectories",
             f"  deterministic return (first train_horizon steps, mean): {ev.metrics[names.EVAL_RETURN]:.1f}",
             "  final error " + ", ".join(f"> {thr}: {100 * ev.metrics[m]:.2f}%"
                                          for m, thr in names.ERROR_THRESHOLDS.items())]
    from peglab.evaluation.confusion import COUNTS
    from peglab.evaluation.protocol import audit_legend

    BOX = "box_edge_failures"

    shown = tuple(m for m in names.AUDIT_SHOWN if m in ev.audit)  # the task's (the motor has no certified set)
    lines.append("  stability audit: " + ", ".join(
        f"{m} {'n/a' if ev.audit[m] is None or ev.audit[m] != ev.audit[m] else f'{100 * ev.audit[m]:.2f}%'}"
        for m in shown))
    lines.append(audit_legend(shown=shown))
    for c in ev.confusion.to_dict("records"):  # the same audit, trajectory by trajectory
        c = {k: v if k == "threshold" else int(v) for k, v in c.items() if k in ("threshold", *COUNTS, BOX)}
        rate = lambda a, b: "n/a" if a + b == 0 else f"{100 * a / (a + b):.1f}%"  # noqa: E731
        lines.append(f"  predicted against measured, error > {c['threshold']:g}: TP {c['tp']}, FP {c['fp']}, "
                     f"FN {c['fn']}, TN {c['tn']} (precision {rate(c['tp'], c['fp'])}, recall "
                     f"{rate(c['tp'], c['fn'])}; {c[BOX]} failures at the box edge)")
    lines.append(f"  rows: {ev.path}/ ({names.EVAL_FILE}, {names.AUDIT_FILE}, {names.SUMMARY_FILE})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path, help="a cell folder (finished, or stopped with a checkpoint)")
    ap.add_argument("--mark", type=int, default=None,
                    help="the checkpoint mark, in training episodes (default: the latest checkpoint)")
    ap.add_argument("--distribution", default="train", choices=DISTRIBUTIONS,
                    help="train: the training dynamics; shifted: the generalisation test's (default: train)")
    ap.add_argument("--trajectories", type=int, default=None,
                    help="test trajectories (default: the cell's scale.eval_trajectories)")
    ap.add_argument("--samples", type=int, default=None, help="the audit's draws (default: the cell's audit.samples)")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default: cpu)")
    ap.add_argument("--threads", default="auto", help="torch threads, as the config key threads (default: auto)")
    ap.add_argument("--force", action="store_true", help="redo an evaluation that is already on disk")
    args = ap.parse_args(argv)
    import logging

    from peglab.jobs.evaluate import evaluate_cell

    logging.basicConfig(level=logging.INFO, format="%(message)s")  # the evaluation's progress lines (stderr)
    try:
        ev = evaluate_cell(args.cell, mark=args.mark, distribution=args.distribution,
                           trajectories=args.trajectories, samples=args.samples, device=args.device,
                           threads=args.threads, force=args.force)
    except ValueError as exc:
        print(f"peglab evaluate: error: {exc}", file=sys.stderr)
        return 2
    print(format_evaluation(ev))
    return 0


if __name__ == "__main__":
    sys.exit(main())
