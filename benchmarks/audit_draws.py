"""How far the fixed test set's failure fraction sits from its distribution's (the common random numbers).

Every cell is evaluated on the same test draws (`eval_seed`) and audited on the same draws (`audit_seed`), so
a test set that happens to hold more or less of a policy's failure region shifts every cell's measured fraction
the same way. For one checkpoint: the audit's predicted fraction of final errors above `--threshold` (the
equilibrium solve of `peglab.evaluation.protocol.predict`, the cell's audit settings, no rollout) on the test
set, on the audit's draws and on `--sets` other sets of as many draws of the same distribution.

    python -m benchmarks.audit_draws CELL CHECKPOINT [--sets 20] [--threshold 0.2] [--distribution train]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch

from peglab.cells.checkpoints import cell_config, policy_at
from peglab.cells.store import CellFiles
from peglab.envs import task
from peglab.evaluation.protocol import audit_seed, eval_seed, predict
from peglab.learning.policy import mean_module

OTHER_SEEDS = 7_000_000  # the other sets' generator seeds: OTHER_SEEDS + k, apart from eval_seed and audit_seed


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path, help="a cell folder (a `peglab policies` copy will do)")
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--sets", type=int, default=20)
    ap.add_argument("--threshold", type=float, default=0.2)
    ap.add_argument("--distribution", choices=("train", "shifted"), default="train")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = cell_config(CellFiles(args.cell))
    policy = mean_module(policy_at(cfg, args.checkpoint, torch.device("cpu")))
    sim = task(cfg.env.name).simulator()

    def fraction(seed: int, n: int) -> float:
        draws = sim.sample(cfg.env, n, torch.Generator().manual_seed(seed), args.distribution, torch.device("cpu"))
        with torch.no_grad():
            return float((predict(cfg, policy, draws).predicted_error > args.threshold).float().mean())

    n = cfg.scale.eval_trajectories
    test = fraction(eval_seed(cfg, args.distribution), n)
    audit = fraction(audit_seed(cfg, args.distribution), cfg.audit.samples)
    others = [fraction(OTHER_SEEDS + k, n) for k in range(args.sets)]
    print(f"{args.checkpoint.name}: predicted > {args.threshold} on the test set ({n} draws) {100 * test:.2f}%, on "
          f"the audit's {cfg.audit.samples} draws {100 * audit:.3f}%; on {args.sets} other sets of {n}: median "
          f"{100 * statistics.median(others):.2f}% (range {100 * min(others):.1f}-{100 * max(others):.1f}%), "
          f"{sum(o >= test for o in others)} of them at or above the test set's")


if __name__ == "__main__":
    main()
