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

from peglab.evaluation.costs import EVAL_COMPILE_GAIN, EVAL_SECONDS_PER_MILLION_STEPS
from peglab.runtime import interrupts
from peglab.runtime.compiling import AUTO_MIN_EVAL_STEPS
from peglab.schema import budget
from peglab.schema.costs import arm_hours, queued_arm_hours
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
    seed-episode in a replicate group of the scale's seeds (costs.GROUP_GAIN) unless `scale.arms` splits it per
    seed, compiled where compile=auto compiles (costs.COMPILE_GAIN), evaluation per policy; only `scale.arms` where
    it is set."""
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
        own = [] if any(o.startswith("threads=") for o in common) else [f"threads={threads}"]  # the user's wins
        base = ["-m", f"experiment={exp}", *own, *common, f"algo={algo}", f"net={net}"]
        if max(arm.actor, arm.critic) >= WIDE_SPLIT_MIN_WIDTH:
            hours = queued_arm_hours(scale, arm, 1)
            jobs += [(f"{arm.label} seed {s}", [*base, f"seed={s}"], hours) for s in entry_seeds(entry, scale["seeds"])]
        else:
            jobs.append((f"{arm.label} seeds {scale['seeds']}", base,
                         queued_arm_hours(scale, arm, len(scale["seeds"]))))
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
