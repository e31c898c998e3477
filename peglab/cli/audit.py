"""Audit a finished cell or a checkpoint: `peglab audit PATH [--samples N] [--distributions ...]`.

PATH is a cell folder (its latest checkpoint is audited) or a checkpoint file inside one. Prints the audit's
fractions (design §7) for each distribution; `--json` prints them as JSON instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from peglab.algos import spec
from peglab.checkpoints import cell_config, policy_at
from peglab.config import DISTRIBUTIONS
from peglab.policy import mean_module
from peglab.protocol import audit_bounds, audit_seed
from peglab.stability.audit import METRICS, audit_policy
from peglab.store import CellFiles


def audit_path(path: Path, samples: int | None, distributions: list[str]) -> dict[str, dict[str, float]]:
    if path.is_file():
        ckpt, cell = path, CellFiles(path.parent.parent)
    else:
        cell = CellFiles(path)
        ckpt = cell.latest_checkpoint()
    cfg = cell_config(cell)
    if samples is not None:
        cfg = dataclasses.replace(cfg, audit=dataclasses.replace(cfg.audit, samples=samples))
    device = torch.device("cpu")
    trained = spec(cfg.algo.name).trained
    if trained and ckpt is None:
        raise ValueError(f"{cell.root} has no checkpoint to audit yet")
    actor = policy_at(cfg, ckpt if trained else None, device)
    policy, bounds = mean_module(actor), audit_bounds(cfg)
    out = {}
    for dist in distributions:
        res = audit_policy(policy, cfg.env, cfg.audit, integral_input=cfg.algo.integral_input, bounds=bounds,
                           distribution=dist, seed=audit_seed(cfg, dist), device=device)
        out[dist] = {m: res.fractions[m] for m in METRICS} | {"n": cfg.audit.samples}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab audit", description=__doc__.splitlines()[0])
    ap.add_argument("path", type=Path, help="a cell folder or a checkpoint file")
    ap.add_argument("--samples", type=int, default=None, help="(mu, goal) draws (default: the cell's audit.samples)")
    ap.add_argument("--distributions", nargs="+", default=["train", "shifted"], choices=DISTRIBUTIONS)
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(argv)
    try:
        result = audit_path(args.path, args.samples, args.distributions)
    except ValueError as exc:
        print(f"peglab audit: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for dist, fr in result.items():
            print(f"{args.path} [{dist}, n={fr['n']}]")
            for m in METRICS:
                print(f"  {m:<24} {100 * fr[m]:7.3f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
