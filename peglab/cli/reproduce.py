"""`make reproduce-paper SCALE=tiny|quick|paper`: every preset of the paper, then the aggregator.

Runs, through the command line (`python -m peglab ... -m`), the scale's `presets` in the order of
`peglab.presets.PRESETS`, which trains each (algo, net, seed) cell once: the training presets, smallest grid
first (their shared cells are skipped as done), then generalization (reads the trained cells' checkpoints), the
PI baseline on both distributions, then `peglab knobs` (each policy's gains per checkpoint) and
`python -m peglab.aggregate`. A failed cell does not stop the rest; rerunning the same command resumes what is
unfinished. Each preset's wall time is written to `<sweep dir>/reproduce_timings.csv`.

At `SCALE=quick` and `SCALE=paper` it first prints the estimated CPU-hours per preset (from per-episode costs
measured on a 2-core machine, one torch thread per cell) and how to send the same sweeps to SLURM instead.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from peglab import budget, interrupts
from peglab.algos import spec
from peglab.compiling import AUTO_MIN_EPISODES, AUTO_MIN_TRAJECTORIES
from peglab.presets import CONF_DIR, PRESETS, evaluates_checkpoints, preset_arms, trained_by

ORDER = PRESETS  # a scale's `presets` run in this order (those reading checkpoints last)
# The cost model's measured inputs (where and when each was measured: docs/architecture.md, "Cost model"):
# seconds of one core per training episode (4000 frames and their PPO updates) of a lone eager ppo_tc cell, by
# width; an algorithm's `cost_factor` (peglab.algos) scales it (C-PPO's monotone nets: 1.5).
SECONDS_PER_EPISODE = {16: 0.43, 32: 0.45, 64: 0.53, 128: 0.74, 256: 1.3, 512: 4.2}
EVAL_SECONDS_PER_MILLION_STEPS = {16: 0.6, 32: 0.7, 64: 0.9, 128: 2.0, 256: 5.0, 512: 16.0}
# A replicate group of 5's env-steps/s over a lone cell's, by width (`make bench`); 16 and 64 take 32's figure,
# 128 256's; a group of K < 5 gains at most K.
GROUP_GAIN = {32: 3.6, 256: 1.5, 512: 1.0}
GAIN_OF_WIDTH = {16: 32, 32: 32, 64: 32, 128: 256, 256: 256, 512: 512}
# compile=auto compiles runs of >= compiling.AUTO_MIN_EPISODES episodes (quick, paper): a compiled group of 5's
# throughput over the eager group's, by width, and a compiled 3x32 rollout's speed over the eager one's.
COMPILE_GAIN = {32: 1.45, 256: 1.10, 512: 1.12}
EVAL_COMPILE_GAIN = 1.69


def group_gain(width: int, seeds: int) -> float:
    """How much faster than `seeds` lone cells a group of them trains (>= 1)."""
    return max(1.0, min(float(seeds), GROUP_GAIN[GAIN_OF_WIDTH[width]]))


def scale_config(scale: str) -> dict:
    path = CONF_DIR / "scale" / f"{scale}.yaml"
    if not path.exists():
        options = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise SystemExit(f"peglab reproduce: error: SCALE={scale!r} is not a scale; allowed: {options}")
    return yaml.safe_load(path.read_text())


def presets_of(scale: dict) -> list[str]:
    """The scale's presets (`scale.presets`), in the order they run."""
    unknown = [p for p in scale.get("presets", ORDER) if p not in ORDER]
    if unknown:
        raise SystemExit(f"peglab reproduce: error: scale.presets={unknown} are not presets; "
                         f"allowed: {', '.join(ORDER)}")
    return [p for p in ORDER if p in scale.get("presets", ORDER)]


def estimate_cpu_hours(scale: dict) -> dict[str, float]:
    """CPU-hours per preset, counting each shared cell for the first preset that trains it; training is per
    seed-episode in a replicate group of the scale's seeds (GROUP_GAIN), compiled where compile=auto compiles
    (COMPILE_GAIN), evaluation per policy."""
    seen: set = set()
    out = {}
    seeds = len(scale["seeds"])
    compiled = scale["episodes"] >= AUTO_MIN_EPISODES  # what compile=auto does
    for exp in presets_of(scale):
        secs = 0.0
        for arm in preset_arms(exp):
            key = (arm.algo, arm.actor, arm.critic)
            width = max(arm.actor, arm.critic)
            sc = budget.scale_for(scale, width)  # the widest cells' own budget, where the scale has one
            if evaluates_checkpoints(exp):  # a generalize job: compiled from AUTO_MIN_TRAJECTORIES on
                secs += seeds * sc["eval_trajectories"] * 8000 / 1e6 * EVAL_SECONDS_PER_MILLION_STEPS[arm.actor] \
                    / (EVAL_COMPILE_GAIN if sc["eval_trajectories"] >= AUTO_MIN_TRAJECTORIES else 1.0)
                continue
            if key in seen:
                continue
            seen.add(key)
            train = sc["episodes"] * (SECONDS_PER_EPISODE[arm.actor] + SECONDS_PER_EPISODE[arm.critic]) / 2
            train *= spec(arm.algo).cost_factor  # C-PPO's monotone nets
            train /= group_gain(width, seeds)  # the seeds train as one group
            evals = len(sc["eval_marks"]) * sc["eval_trajectories"] * 8000 / 1e6 * \
                EVAL_SECONDS_PER_MILLION_STEPS[width]
            if compiled:
                train /= COMPILE_GAIN[GAIN_OF_WIDTH[width]]
                evals /= EVAL_COMPILE_GAIN
            secs += seeds * (train + evals)
        out[exp] = secs / 3600
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab reproduce", description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="tiny")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="jobs run in parallel (joblib); each job "
                    "trains every seed of one (algo, net) cell as a replicate group")
    ap.add_argument("--presets", nargs="+", choices=ORDER, default=None, metavar="PRESET",
                    help=f"run these presets instead of the scale's `presets` (of {', '.join(ORDER)}, run in "
                    "that order)")
    ap.add_argument("--name", default="paper")
    ap.add_argument("--out-dir", default="outputs")
    ap.add_argument("overrides", nargs="*", help="extra overrides for every cell (e.g. device=cuda)")
    args = ap.parse_args(argv)
    scale = scale_config(args.scale)
    if args.presets:
        for exp in args.presets:
            if evaluates_checkpoints(exp) and not trained_by(exp, args.presets):
                print(f"peglab reproduce: note: {exp} evaluates the checkpoints of "
                      f"{' or '.join(trained_by(exp, ORDER))}'s cells; they must be done")
        scale = {**scale, "presets": args.presets}
    if args.scale != "tiny":
        est = estimate_cpu_hours(scale)
        print(f"Estimated CPU-hours at scale={args.scale} (one core per job, each job a replicate group of the "
              "scale's seeds; measured per-episode costs and group gains; a GPU changes this):")
        for exp, h in est.items():
            print(f"  {exp:<20} {h:8.1f}")
        print(f"  {'total':<20} {sum(est.values()):8.1f}  (/ {args.jobs} parallel jobs here)")
        print("To run it on a SLURM cluster instead, send each preset as an array job, e.g.:\n"
              f"  python -m peglab experiment=overfitting scale={args.scale} -m hydra/launcher=submitit_slurm \\\n"
              "      hydra.launcher.partition=<partition> hydra.launcher.timeout_min=1440 \\\n"
              "      hydra.launcher.cpus_per_task=1 hydra.launcher.mem_gb=4 hydra.launcher.array_parallelism=64\n"
              "(docs/reproducing.md, 'Launchers and clusters'): one array task per (algo, net), each training every "
              "seed; rerunning skips the cells that are done.")
    launcher = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.jobs}"] if _has_joblib() and args.jobs > 1 \
        else []
    common = [f"scale={args.scale}", f"name={args.name}", f"out_dir={args.out_dir}", *args.overrides]
    sweep = Path(args.out_dir) / args.name / args.scale
    steps = [(exp, ["-m", f"experiment={exp}", *common, *launcher]) for exp in presets_of(scale)]
    # PI has no training and no seed: one cell per distribution (the generalization preset would make one per seed)
    steps += [("pi", ["algo=pi", *common]), ("pi_shifted", ["experiment=generalization", "algo=pi", "seed=0", *common])]
    rc, signum = 0, None
    timings = []
    running: list[subprocess.Popen] = []
    with interrupts.forwarding(lambda: [p.pid for p in running if p.poll() is None]):
        for label, cli in steps:
            print(f"peglab reproduce: {label}: python -m peglab {' '.join(cli)}", flush=True)
            t0 = time.monotonic()
            running[:] = [subprocess.Popen([sys.executable, "-m", "peglab", *cli])]
            code = running[0].wait()
            timings.append((label, time.monotonic() - t0, code))
            print(f"peglab reproduce: {label}: exit {code} after {timings[-1][1] / 60:.1f} min", flush=True)
            rc = rc or code
            if (signum := interrupts.requested()) is not None:
                break
    sweep.mkdir(parents=True, exist_ok=True)
    (sweep / "reproduce_timings.csv").write_text("step,seconds,exit\n" + "".join(
        f"{lab},{sec:.1f},{code}\n" for lab, sec, code in timings))
    if signum is not None:
        print(f"peglab reproduce: stopped by {signal.Signals(signum).name} after {timings[-1][0]}: the running "
              "cells wrote their checkpoints; rerun the same command to resume", flush=True)
        return 128 + signum
    knobs = subprocess.run([sys.executable, "-m", "peglab", "knobs", str(sweep)])  # read by the aggregator
    agg = subprocess.run([sys.executable, "-m", "peglab.aggregate", str(sweep)])
    print(f"peglab reproduce: report: {sweep / 'report' / 'report.md'}")
    return rc or knobs.returncode or agg.returncode


def _has_joblib() -> bool:
    import importlib.util

    return importlib.util.find_spec("hydra_plugins.hydra_joblib_launcher") is not None


if __name__ == "__main__":
    sys.exit(main())
