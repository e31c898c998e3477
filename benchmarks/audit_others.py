"""The stability audit of another implementation's kept policies, as a peglab cell's marks are audited.

`benchmarks.learning` keeps each mark's weights of another implementation (`<impl>-seed<k>-ep<m>.pt`) and its
test rollouts (`<impl>-seed<k>.json`, or the `.state` of a run still going), but no audit. This audits them after
the fact with the cell's settings and draws (`audit_policy` on `audit.samples` draws of the training distribution,
`audit_seed`), and predicts each test trajectory's final error from its own draw (`predict`), so that the three
numbers of the overfitting report's audit table (measured / per-trajectory prediction / audit) exist for it too.
Writes `<impl>-seed<k>-audit.csv` beside (audit.csv's columns, plus the rows `test_gt_0.2` and `test_pred_gt_0.2`:
the measured and predicted fractions of the test trajectories); a mark already in it is not audited again.

    python -m benchmarks.audit_others RUN_DIR --impl sb3 --seeds 0,1 [--marks 1500,2000] [overrides ...]

The overrides are the run's own (`benchmarks.learning`'s extra ones, e.g. `net=256`), so that the policy is built
at its width; the run's `scale.eval_trajectories` is read from its test rows.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import torch

from benchmarks import others
from peglab import names
from peglab.envs import task
from peglab.evaluation.protocol import audit_bounds, audit_seed, predict
from peglab.stability.audit import audit_policy

COLUMNS = (names.EVAL_MARK, names.DISTRIBUTION, "metric", "value", "n")
THRESHOLD = 0.2


def audit_mark(cfg, run, entry: dict, mark: int, weights: Path) -> list[tuple]:
    """One mark's rows: the audit's fractions on its draws, and the test trajectories' measured and predicted
    fractions above THRESHOLD."""
    run.load_weights(torch.load(weights, weights_only=True))
    policy = others.MeanAction(run)
    t = task(cfg.env.name)
    res = audit_policy(policy, cfg.env, cfg.audit, integral_input=cfg.algo.integral_input, bounds=audit_bounds(cfg),
                       distribution="train", seed=audit_seed(cfg, "train"))
    rows = [(mark, "train", m, res.fractions[m], res.n[m]) for m in names.AUDIT_METRICS if m in res.fractions]
    ev = entry["eval"]
    traj = {k: torch.tensor(ev[k], dtype=torch.float32) for k in (*t.params, *t.goals)}
    with torch.no_grad():
        pred = predict(cfg, policy, traj).predicted_error
    measured = torch.tensor(ev[names.FINAL_ERROR])
    n = len(measured)
    rows += [(mark, "train", f"test_gt_{THRESHOLD}", float((measured > THRESHOLD).double().mean()), n),
             (mark, "train", f"test_pred_gt_{THRESHOLD}", float((pred > THRESHOLD).double().mean()), n)]
    return rows


def audit_run(run_dir: Path, impl: str, seed: int, marks: list[int] | None, overrides: list[str]) -> Path:
    from peglab.cli import compose

    entries = others.read_run(run_dir / f"{impl}-seed{seed}.json")[0]["marks"]
    n = len(next(iter(entries.values()))["eval"][names.FINAL_ERROR])
    cfg = compose([*overrides, "algo=ppo_tc", f"seed={seed}", f"scale.eval_trajectories={n}"])
    out = run_dir / f"{impl}-seed{seed}-audit.csv"
    have = set()
    if out.exists():
        with out.open() as f:
            have = {int(r[names.EVAL_MARK]) for r in csv.DictReader(f)}
    else:
        out.write_text(",".join(COLUMNS) + "\n")
    run = others.IMPLS[impl](cfg)
    for mark in sorted(int(m) for m in entries):
        if (marks is not None and mark not in marks) or mark in have:
            continue
        rows = audit_mark(cfg, run, entries[str(mark)], mark, run_dir / f"{impl}-seed{seed}-ep{mark}.pt")
        with out.open("a", newline="") as f:  # mark by mark: an interrupted audit keeps the marks it finished
            csv.writer(f).writerows(rows)
        got = {r[2]: r[3] for r in rows}
        print(f"{impl} seed {seed} mark {mark}: > {THRESHOLD} measured {100 * got[f'test_gt_{THRESHOLD}']:.1f}%, "
              f"predicted per trajectory {100 * got[f'test_pred_gt_{THRESHOLD}']:.1f}%, audit "
              f"{100 * got[f'pred_gt_{THRESHOLD}']:.2f}% of {cfg.audit.samples} draws", flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="benchmarks.learning's --out/--name folder")
    ap.add_argument("--impl", choices=sorted(others.IMPLS), default="sb3")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds (default 0)")
    ap.add_argument("--marks", default=None, help="comma-separated marks (default: every evaluated mark)")
    ap.add_argument("overrides", nargs="*", help="the run's own peglab overrides, e.g. net=256")
    args = ap.parse_intermixed_args(argv)
    torch.set_num_threads(1)
    marks = None if args.marks is None else [int(m) for m in args.marks.split(",")]
    for seed in (int(s) for s in args.seeds.split(",")):
        print(audit_run(args.run_dir, args.impl, seed, marks, args.overrides))


if __name__ == "__main__":
    main()
