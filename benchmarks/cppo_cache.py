"""C-PPO's weight cache (peglab.algos.cppo_mean.WeightCache) against no cache, side by side in one process:
an evaluation rollout of one C-PPO policy, and a C-PPO group's training iterations (collection + update), each
timed with the cache on and off in alternation, medians and ranges over rounds. Prints a Markdown table.

    python -m benchmarks.cppo_cache --widths 32,512 --rounds 3
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from peglab.cli.compose import compose
from peglab.config import solo
from peglab.evaluation.rollout import rollout
from peglab.learning.policy import build_group, gaussian_head
from peglab.runtime import speedups


def time_rollout(cfg, mean, n: int, horizon: int) -> float:
    t = time.perf_counter()
    rollout(mean, cfg.env, n=n, horizon=horizon, seed=cfg.eval_seed, distribution="train", integral_input=True)
    return time.perf_counter() - t


def time_training(width: int, iterations: int) -> float:
    """Seconds of `iterations` training iterations of a C-PPO group of 2 (16 envs), after one untimed."""
    import tempfile

    from peglab.cells.store import CellFiles
    from peglab.jobs.train import start_group
    from peglab.learning.frozen import frozen_batches

    cfg = compose(["algo=cppo", f"net={width}", "scale.wide=null", "progress=none", "threads=1"])
    cfgs = [solo(cfg, s) for s in (0, 1)]
    with tempfile.TemporaryDirectory() as tmp:
        files = [CellFiles(f"{tmp}/s{s}") for s in (0, 1)]
        run = start_group(cfgs, files, torch.device("cpu"), False)
        try:
            t = None
            for i, batch in enumerate(frozen_batches(run.collector)):
                if i == 1:
                    t = time.perf_counter()
                run.update(batch, run.group.generators)  # GAE, then ppo_update
                if i == iterations:
                    return time.perf_counter() - t
        finally:
            run.collector.shutdown()
    raise AssertionError("unreachable")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--widths", default="32,512")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--eval-n", type=int, default=16)
    p.add_argument("--eval-h", type=int, default=2000)
    p.add_argument("--iterations", type=int, default=3)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for width in (int(w) for w in args.widths.split(",")):
        cfg = compose(["algo=cppo", f"net={width}", "scale.wide=null"])
        group = build_group([solo(cfg, 0)], torch.device("cpu"))
        mean = gaussian_head(group.solo_actors[0]).mean
        times: dict[tuple[str, bool], list[float]] = {}
        for _ in range(args.rounds):
            for cache in (False, True):
                with speedups.applied({"weight_cache": cache}):  # the switch (peglab.runtime.speedups)
                    times.setdefault(("eval", cache), []).append(time_rollout(cfg, mean, args.eval_n, args.eval_h))
                    times.setdefault(("train", cache), []).append(time_training(width, args.iterations))
        for what in ("eval", "train"):
            off, on = times[(what, False)], times[(what, True)]
            ratios = [a / b for a, b in zip(off, on, strict=True)]
            rows.append((width, what, statistics.median(off), statistics.median(on), statistics.median(ratios),
                         min(ratios), max(ratios)))
    print("| width | phase | no cache (s) | cache (s) | speed-up median (range) |")
    print("|---|---|---|---|---|")
    for width, what, off, on, med, lo, hi in rows:
        phase = (f"evaluation rollout, {args.eval_n} x {args.eval_h} steps" if what == "eval"
                 else f"training, group of 2, {args.iterations} iterations of 2048 frames per seed")
        print(f"| 3x{width} | {phase} | {off:.2f} | {on:.2f} | {med:.2f} ({lo:.2f}-{hi:.2f}) |")


if __name__ == "__main__":
    main()
