"""`make reproduce-paper SCALE=tiny|quick|workstation|paper`: every preset of the paper, then the aggregator.

Runs, through the command line (`python -m peglab ... -m`), the scale's `presets` in the order of
`peglab.schema.presets.PRESETS`, which trains each (algo, net, seed) cell once: the training presets, smallest grid
first (their shared cells are skipped as done), then generalization (reads the trained cells' checkpoints), the
PI baseline on both distributions, then `peglab knobs` (each policy's gains per checkpoint) and
`python -m peglab.aggregate`. A scale with `arms` (scale=workstation) runs only those arms of its training
presets, in that order, as a queue of `--jobs` processes: a wide arm's seeds one process each, a narrow arm's as
one replicate group. A failed cell does not stop the rest; rerunning the same command resumes what is unfinished.
Each step's wall time is written to `<sweep dir>/reproduce_timings.csv`.

At every scale but tiny it first prints the estimated CPU-hours per preset (from per-episode costs measured on a
2-core machine, one torch thread per cell; wide cells by their FLOPs), per arm where the scale lists its arms, and
how to send the same sweeps to SLURM instead.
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

from peglab.algos import spec
from peglab.evaluation.costs import EVAL_COMPILE_GAIN, EVAL_SECONDS_PER_MILLION_STEPS
from peglab.runtime import interrupts
from peglab.runtime.compiling import AUTO_MIN_EPISODES, AUTO_MIN_EVAL_STEPS
from peglab.schema import budget
from peglab.schema.presets import (
    CONF_DIR,
    PRESETS,
    WIDE_SPLIT_MIN_WIDTH,
    arm_of,
    entry_seeds,
    evaluates_checkpoints,
    planned_seeds,
    preset_arms,
    selected_arms,
    trained_by,
)

ORDER = PRESETS  # a scale's `presets` run in this order (those reading checkpoints last)
# The cost model's measured inputs (where and when each was measured: docs/architecture.md, "Cost model"):
# seconds of one core per training episode (4000 frames and their PPO updates) of a lone eager ppo_tc cell, by
# width; an algorithm's `cost_factor` (peglab.algos) scales it (C-PPO's monotone nets: 1.5).
SECONDS_PER_EPISODE = {16: 0.43, 32: 0.45, 64: 0.53, 128: 0.74, 256: 1.3, 512: 4.2}
# A replicate group of 5's env-steps/s over a lone cell's, by width (`make bench`); 16 and 64 take 32's figure,
# 128 256's; a group of K < 5 gains at most K.
GROUP_GAIN = {32: 3.6, 256: 1.5, 512: 1.0}
GAIN_OF_WIDTH = {16: 32, 32: 32, 64: 32, 128: 256, 256: 256, 512: 512}
# compile=auto compiles runs of >= compiling.AUTO_MIN_EPISODES episodes (quick, paper): a compiled group of 5's
# throughput over the eager group's, by width (the evaluation's costs: peglab.evaluation.costs).
COMPILE_GAIN = {32: 1.45, 256: 1.10, 512: 1.12}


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


# From this width on the update is matmul-bound and costs its FLOPs (a cell of any width has them counted by
# `update_flops`, checked against torch's FlopCounterMode in `make bench`): seconds = FLOPs / UPDATE_GFLOPS, the
# compiled wide update's achieved rate here, one thread, the other core busy, and the rest of an iteration
# (collection, GAE, rows) COLLECTION_SHARE of it (docs/performance.md, "The wide nets against the matmul limit").
FLOP_MODEL_MIN_WIDTH = 128
UPDATE_GFLOPS = 45.0
COLLECTION_SHARE = 0.1


def _env() -> dict:
    return yaml.safe_load((CONF_DIR / "env" / "peg.yaml").read_text())


def _algo_key(algo: str, key: str):
    """`key` of conf/algo/<algo>.yaml, or of the option its defaults list extends (cppo's ppo_tc)."""
    node = yaml.safe_load((CONF_DIR / "algo" / f"{algo}.yaml").read_text())
    if key in node:
        return node[key]
    parents = [d for d in node.get("defaults", []) if isinstance(d, str) and d != "_self_"]
    return _algo_key(parents[0], key) if parents else None


def update_flops(algo: str, actor: int, critic: int, depth: int = 3) -> float:
    """Matmul FLOPs of PPO's update per env-step: every epoch, each network's forward, its weight gradients and
    the input gradients of all its layers but the first (2 FLOPs a multiply-add)."""
    a = spec(algo)
    n_in = 4 if _algo_key(algo, "integral_input") else 2  # [e, sigma] or [e]
    nets = a.actor_nets(actor, depth) if a.actor_nets else [[(n_in, actor), *[(actor, actor)] * (depth - 1),
                                                               (actor, 2)]]
    nets += [[(n_in, critic), *[(critic, critic)] * (depth - 1), (critic, 1)]]
    macs = sum(3 * sum(i * o for i, o in net) - net[0][0] * net[0][1] for net in nets)
    return 2.0 * macs * int(_algo_key(algo, "num_epochs"))


def seconds_per_episode(algo: str, actor: int, critic: int, compiled: bool) -> float:
    """One seed's training episode on one core: the FLOP model for wide cells, the measured table below that."""
    width = max(actor, critic)
    if width >= FLOP_MODEL_MIN_WIDTH:
        secs = int(_env()["train_horizon"]) * update_flops(algo, actor, critic) / (UPDATE_GFLOPS * 1e9)
        secs /= 1 - COLLECTION_SHARE
        return secs if compiled else secs * COMPILE_GAIN[GAIN_OF_WIDTH[width]]
    secs = (SECONDS_PER_EPISODE[actor] + SECONDS_PER_EPISODE[critic]) / 2 * spec(algo).cost_factor
    return secs / COMPILE_GAIN[GAIN_OF_WIDTH[width]] if compiled else secs


def arm_hours(arm, sc: dict, seeds: int, grouped: bool) -> float:
    """CPU-hours of one trained arm at its budget `sc`: every seed's training (a replicate group's gain where
    `grouped`) and its evaluations at the marks."""
    width = max(arm.actor, arm.critic)
    compiled = sc["episodes"] >= AUTO_MIN_EPISODES  # what compile=auto does
    train = sc["episodes"] * seconds_per_episode(arm.algo, arm.actor, arm.critic, compiled)
    if grouped:
        train /= group_gain(width, seeds)
    evals = len(sc["eval_marks"]) * sc["eval_trajectories"] * 8000 / 1e6 * EVAL_SECONDS_PER_MILLION_STEPS[width]
    if compiled:
        evals /= EVAL_COMPILE_GAIN
    return seeds * (train + evals) / 3600


def estimate_cpu_hours(scale: dict) -> dict[str, float]:
    """CPU-hours per preset, counting each shared cell for the first preset that trains it; training is per
    seed-episode in a replicate group of the scale's seeds (GROUP_GAIN) unless `scale.arms` splits it per seed,
    compiled where compile=auto compiles (COMPILE_GAIN), evaluation per policy; only `scale.arms` where it is set."""
    seen: set = set()
    out = {}
    seeds = len(scale["seeds"])
    planned = planned_seeds(scale.get("arms"), scale["seeds"])  # what scale.arms trains of each arm
    for exp in presets_of(scale):
        secs = 0.0
        for arm in selected_arms(exp, scale.get("arms")):
            key = (arm.algo, arm.actor, arm.critic)
            width = max(arm.actor, arm.critic)
            sc = budget.scale_for(scale, width)  # the widest cells' own budget, where the scale has one
            if evaluates_checkpoints(exp):  # a generalize job: compiled from AUTO_MIN_EVAL_STEPS on
                secs += seeds * sc["eval_trajectories"] * 8000 / 1e6 * EVAL_SECONDS_PER_MILLION_STEPS[arm.actor] \
                    / (EVAL_COMPILE_GAIN if sc["eval_trajectories"] * 8000 >= AUTO_MIN_EVAL_STEPS else 1.0)
                continue
            if key in seen:
                continue
            seen.add(key)
            split = scale.get("arms") is not None and width >= WIDE_SPLIT_MIN_WIDTH
            secs += 3600 * arm_hours(arm, sc, len(planned.get(key, scale["seeds"])), grouped=not split)
        out[exp] = secs / 3600
    return out


def arm_jobs(scale: dict, common: list[str], threads: int) -> list[tuple[str, list[str], float]]:
    """`scale.arms` as a queue of jobs in its order: (label, the command line's arguments, CPU-hours): an arm's
    seeds (those its entry names after "@", else the scale's) one process each from WIDE_SPLIT_MIN_WIDTH units on
    (a group gains nothing there), else one replicate group; each arm under the first training preset whose grid
    holds it."""
    jobs = []
    trains = [p for p in presets_of(scale) if not evaluates_checkpoints(p)]
    for entry in scale["arms"]:
        algo, net, arm = arm_of(entry)
        exp = next(p for p in trains if arm in preset_arms(p))
        sc = budget.scale_for(scale, max(arm.actor, arm.critic))
        base = ["-m", f"experiment={exp}", f"threads={threads}", *common, f"algo={algo}", f"net={net}"]
        if max(arm.actor, arm.critic) >= WIDE_SPLIT_MIN_WIDTH:
            hours = arm_hours(arm, sc, 1, grouped=False)
            jobs += [(f"{arm.label} seed {s}", [*base, f"seed={s}"], hours) for s in entry_seeds(entry, scale["seeds"])]
        else:
            jobs.append((f"{arm.label} seeds {scale['seeds']}", base, arm_hours(arm, sc, len(scale["seeds"]), True)))
    return jobs


def run_queue(jobs: list[tuple[str, list[str], float]], workers: int, running: list[subprocess.Popen]
              ) -> list[tuple[str, float, int]]:
    """Each job a `python -m peglab` process, `workers` at a time, in order; after a stop signal none starts.
    Returns (label, seconds, exit status) per job run."""
    pending, started, timings = list(jobs), {}, []
    while pending or running:
        while pending and len(running) < workers and interrupts.requested() is None:
            label, cli, hours = pending.pop(0)
            print(f"peglab reproduce: {label} (~{hours:.1f} CPU-hours): python -m peglab {' '.join(cli)}", flush=True)
            proc = subprocess.Popen([sys.executable, "-m", "peglab", *cli])
            running.append(proc)
            started[proc.pid] = (label, time.monotonic())
        if interrupts.requested() is not None:
            pending.clear()
        for proc in [p for p in running if p.poll() is not None]:
            running.remove(proc)
            label, t0 = started[proc.pid]
            timings.append((label, time.monotonic() - t0, proc.returncode))
            print(f"peglab reproduce: {label}: exit {proc.returncode} after {timings[-1][1] / 60:.1f} min", flush=True)
        time.sleep(0.2)
    return timings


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
    arms = scale.get("arms")
    common = [f"scale={args.scale}", f"name={args.name}", f"out_dir={args.out_dir}", *args.overrides]
    try:
        queue = arm_jobs(scale, common, max(1, (os.cpu_count() or 1) // args.jobs)) if arms else []
    except ValueError as exc:
        raise SystemExit(f"peglab reproduce: error: scale.arms of conf/scale/{args.scale}.yaml: {exc}") from None
    except StopIteration:
        raise SystemExit(f"peglab reproduce: error: scale.arms={arms} of conf/scale/{args.scale}.yaml: each entry "
                         "algo:net[@seeds], in a grid of the scale's presets") from None
    if args.scale != "tiny":
        est = estimate_cpu_hours(scale)
        print(f"Estimated CPU-hours at scale={args.scale} (one core per job, each job a replicate group of the "
              "scale's seeds, or one seed of a wide arm of scale.arms; measured per-episode costs, FLOP rate and "
              "group gains; a GPU changes this):")
        for exp, h in est.items():
            print(f"  {exp:<20} {h:8.1f}")
        print(f"  {'total':<20} {sum(est.values()):8.1f}  (/ {args.jobs} parallel jobs here)")
        if queue:
            print("scale.arms, in the order they run:")
            for label, _, hours in queue:
                print(f"  {label:<34} {hours:6.1f}")
        print("To run it on a SLURM cluster instead, send each preset as an array job, e.g.:\n"
              f"  python -m peglab experiment=overfitting scale={args.scale} -m hydra/launcher=submitit_slurm \\\n"
              "      hydra.launcher.partition=<partition> hydra.launcher.timeout_min=1440 \\\n"
              "      hydra.launcher.cpus_per_task=1 hydra.launcher.mem_gb=4 hydra.launcher.array_parallelism=64\n"
              "(docs/reproducing.md, 'Launchers and clusters'): one array task per (algo, net), each training every "
              "seed; rerunning skips the cells that are done.")
    launcher = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.jobs}"] if _has_joblib() and args.jobs > 1 \
        else []
    sweep = Path(args.out_dir) / args.name / args.scale
    # with scale.arms the training presets run as its queue of jobs; checkpoint readers after it, as sweeps
    steps = [(exp, ["-m", f"experiment={exp}", *common, *launcher]) for exp in presets_of(scale)
             if not arms or evaluates_checkpoints(exp)]
    # PI has no training and no seed: one cell per distribution (the generalization preset would make one per seed)
    steps += [("pi", ["algo=pi", *common]), ("pi_shifted", ["experiment=generalization", "algo=pi", "seed=0", *common])]
    rc, signum = 0, None
    timings = []
    running: list[subprocess.Popen] = []
    with interrupts.forwarding(lambda: [p.pid for p in running if p.poll() is None]):
        if queue:
            timings += run_queue(queue, args.jobs, running)
            rc = next((code for _, _, code in timings if code), 0)
            signum = interrupts.requested()
        for label, cli in steps if signum is None else ():
            print(f"peglab reproduce: {label}: python -m peglab {' '.join(cli)}", flush=True)
            t0 = time.monotonic()
            running[:] = [subprocess.Popen([sys.executable, "-m", "peglab", *cli])]
            code = running[0].wait()
            running.clear()
            timings.append((label, time.monotonic() - t0, code))
            print(f"peglab reproduce: {label}: exit {code} after {timings[-1][1] / 60:.1f} min", flush=True)
            rc = rc or code
            if (signum := interrupts.requested()) is not None:
                break
    sweep.mkdir(parents=True, exist_ok=True)
    (sweep / "reproduce_timings.csv").write_text("step,seconds,exit\n" + "".join(
        f"{lab},{sec:.1f},{code}\n" for lab, sec, code in timings))
    if signum is not None:
        last = timings[-1][0] if timings else "the start"
        print(f"peglab reproduce: stopped by {signal.Signals(signum).name} after {last}: the running "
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
