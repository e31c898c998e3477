"""A wide arm on a GPU beside the CPU: `python -m benchmarks.gpu_wide [--arm cppo:512c32] [--episodes 320]`.

The prepared device check of the overfitting run (docs/results/overfitting-workstation/): one wide arm's replicate
group of `--seeds` trains `--episodes` episodes at scale=workstation on `--device` (default cuda) with
`compile=true`, through peglab's real path (`peglab.jobs.run_group`), then evaluates one seed's policy on
`--eval-n` test trajectories of 8000 steps; beside it, the same arm as one seed on one CPU thread for
`--cpu-iters` iterations. It prints one table: env-steps/s (summed over the group's seeds, compile excluded:
timed from the first iteration after `--warmup`), the evaluation's seconds and the device's peak memory, and
writes it to `--out` (JSON) for the report. Sized for a short device run at the defaults (docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch


class _Stop(Exception):
    pass


def train(arm: str, seeds: list[int], device: str, episodes: int, warmup: int, threads: int, root: Path,
          max_iters: int | None = None) -> dict:
    """Train the arm's group in `root` (a folder of its own: from scratch); env-steps/s over the iterations after
    `warmup` (the compile falls in those)."""
    from peglab.cli import compose
    from peglab.config import solo
    from peglab.jobs import run_group

    algo, net = arm.split(":")
    cfg = compose([f"algo={algo}", f"net={net}", "scale=workstation", f"scale.episodes={episodes}",
                   "scale.checkpoint_marks=[]", "scale.eval_marks=[]", f"device={device}", "compile=true",
                   f"threads={threads}", "progress=none", "logger=none"])
    stamps: list[float] = []

    def callback(event) -> None:
        stamps.append(time.perf_counter())
        if max_iters is not None and len(stamps) >= max_iters:
            raise _Stop

    dirs = [root / f"seed{s}" for s in seeds]
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    try:
        run_group([solo(cfg, s) for s in seeds], dirs, callback=callback)
    except _Stop:
        pass
    timed = len(stamps) - 1 - warmup
    if timed < 1:
        raise SystemExit(f"benchmarks.gpu_wide: {len(stamps)} iterations are too few after --warmup {warmup}")
    rate = timed * cfg.algo.frames_per_batch * len(seeds) / (stamps[-1] - stamps[warmup])
    out = {"arm": arm, "device": device, "seeds": len(seeds), "iterations": len(stamps),
           "env_steps_per_s": rate, "cell": str(dirs[0])}
    if device.startswith("cuda"):
        out["peak_memory_gib"] = torch.cuda.max_memory_allocated() / 2**30
        out["gpu"] = torch.cuda.get_device_name()
    return out


def evaluate(cell: str, n: int, device: str) -> float:
    """Seconds of the evaluation protocol (n trajectories, the audit) on the cell's last checkpoint."""
    from peglab.jobs.evaluate import evaluate_cell

    t0 = time.perf_counter()
    evaluate_cell(cell, trajectories=n, samples=2000, device=device)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gpu_wide", description=__doc__.split("\n\n")[0])
    p.add_argument("--arm", default="cppo:512c32", help="algo:net (default cppo:512c32)")
    p.add_argument("--seeds", default="0,1,2", help="the group's seeds (0,1,2)")
    p.add_argument("--device", default="cuda")
    p.add_argument("--episodes", type=int, default=320, help="training episodes on the device (320)")
    p.add_argument("--warmup", type=int, default=3, help="iterations not timed (the compile; 3)")
    p.add_argument("--cpu-iters", type=int, default=6, help="iterations of the CPU comparison, one seed (6)")
    p.add_argument("--eval-n", type=int, default=1000, help="test trajectories of the device's evaluation (1000)")
    p.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    with tempfile.TemporaryDirectory(prefix="peglab-gpu-") as tmp:
        dev = train(args.arm, seeds, args.device, args.episodes, args.warmup, 0, Path(tmp) / "device")
        dev["evaluation_s"] = evaluate(dev["cell"], args.eval_n, args.device)
        cpu = train(args.arm, seeds[:1], "cpu", args.episodes, 2, 1, Path(tmp) / "cpu", max_iters=args.cpu_iters)
    dev["cpu_env_steps_per_s_one_seed"] = cpu["env_steps_per_s"]
    dev["speedup_over_one_cpu_seed"] = dev["env_steps_per_s"] / cpu["env_steps_per_s"]
    del dev["cell"]
    for k, v in dev.items():
        print(f"{k:<32} {v:.4g}" if isinstance(v, float) else f"{k:<32} {v}")
    if args.out:
        args.out.write_text(json.dumps(dev, indent=2) + "\n")
    return dev


if __name__ == "__main__":
    main()
