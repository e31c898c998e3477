"""peglab's benchmark suite: `make bench` (or `python -m benchmarks.bench [options]`, from the repository root).

In one run, side by side and interleaved (round-robin windows: peglab, reference, sb3, peglab, ...), at each width
W of `--widths` (3xW actor and critic, 16 envs x 128 steps per batch), it measures PPO training throughput in
env-steps/s of

  (a) peglab: its real training path, `peglab.jobs.run_cell` on a composed config; a window is a fresh cell whose
      per-iteration callback timestamps the iterations and stops it after `--warmup` + `--iters-per-window` of
      them (no evaluation, audit or checkpoint falls inside a window); and replicate groups (`--groups`,
      `--groups-w32`: K seeds in one process, `peglab.jobs.run_group`), their env-steps/s summed over seeds and
      set against the solo cell, the reference and SB3 of the same round;
  (b) reference: `benchmarks.reference_ppo`, a compact pure-torch PPO of the identical algorithm (the yardstick);
  (c) sb3: Stable-Baselines3 PPO on a gymnasium wrapper of the same env (`benchmarks.sb3_ppo`; skipped, saying so,
      without the `bench` extra),

each window's number being (frames of the timed iterations) / (their wall time), after `--warmup` iterations.
It reports the median over `--windows` windows with min-max, and the ratios peglab/reference and peglab/sb3 as the
median (min-max) of the per-round ratios (windows of one round run back to back, so drift cancels).

Also: the evaluation protocol (`peglab.evaluation.rollout.rollout`, `--eval-n` trajectories x `--eval-h` steps, W=32,
with failure tails) against an eager pure-torch rollout of the same computation written here (`eager_rollout`), and a
group of 5 policies in one batched rollout against one policy, each in its own process, with its peak RSS; the
audit's time (`peglab.stability.audit.audit_policy`, `--audit-samples`); the peak RSS of a W=32 training cell (its
real path, with an evaluation mark and the audit), of a group of 5 such cells and of the reference; and, for the
learning-regression check (`--learning`, on by default except with `--quick`), the training return after
`--learning-episodes` episodes of peglab and the reference with the same seeds, and of each of those seeds
trained in one group (against its solo run). Its sections: where a group's time goes (`benchmarks.phases`,
`--phases`), the wide nets' update against the matmul limit (`benchmarks.flops`, `--flops`), and each speed-up of
peglab.runtime.speedups on and off (`benchmarks.switches`, `--speedups`).

It prints the table (Markdown) with the machine, load average, torch threads and versions, and writes it as
CSV and Markdown to `--out` (default benchmarks/results/, git-ignored). Timings are noisy: compare only numbers
from the same run.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import torch

from benchmarks import flops, phases, switches
from benchmarks.common import WindowDone, cell_text, compose_cfg, summary, throughput, window_cfg, window_group

REPO = Path(__file__).resolve().parents[1]
IMPLS = ("peglab", "reference", "sb3")
DEFAULT_OUT = REPO / "benchmarks" / "results"
FULL = dict(widths="32,256,512", windows=5, iters_per_window=5, warmup=2, eval_n=8000, eval_h=8000,
            eval_repeats=1, audit_samples=20000, audit_repeats=3, learning=True, learning_episodes=64,
            learning_seeds="0,1,2", rss=True, groups="5", groups_w32="5,10", **switches.DEFAULTS)
QUICK = dict(FULL, widths="32,256", windows=2, iters_per_window=3, warmup=1, eval_n=1000, eval_h=2000,
             audit_repeats=1, learning=False, **switches.QUICK)


# ------------------------------------------------------------------------------------------------ helpers
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a small smoke configuration (~1-2 minutes): "
                   + ", ".join(f"{k}={v}" for k, v in QUICK.items() if FULL[k] != v))
    p.add_argument("--widths", help=f"comma-separated network widths (default {FULL['widths']})")
    p.add_argument("--windows", type=int, help=f"timed windows per implementation and width ({FULL['windows']})")
    p.add_argument("--iters-per-window", type=int, help=f"timed PPO iterations per window ({FULL['iters_per_window']})")
    p.add_argument("--warmup", type=int, help=f"untimed iterations starting each window, >= 1 ({FULL['warmup']})")
    p.add_argument("--eval-n", type=int, help=f"evaluation trajectories ({FULL['eval_n']})")
    p.add_argument("--eval-h", type=int, help=f"evaluation steps per trajectory ({FULL['eval_h']})")
    p.add_argument("--eval-repeats", type=int, help=f"evaluation runs per implementation ({FULL['eval_repeats']})")
    p.add_argument("--audit-samples", type=int, help=f"audit samples ({FULL['audit_samples']})")
    p.add_argument("--audit-repeats", type=int, help=f"audit runs ({FULL['audit_repeats']})")
    p.add_argument("--learning", action=argparse.BooleanOptionalAction, default=None,
                   help="report the training return after a fixed budget, peglab vs reference (default: on, "
                   "off with --quick)")
    p.add_argument("--learning-episodes", type=int, help=f"its budget in episodes ({FULL['learning_episodes']})")
    p.add_argument("--learning-seeds", help=f"its seeds ({FULL['learning_seeds']})")
    p.add_argument("--phases", action=argparse.BooleanOptionalAction, default=True,
                   help="where a 3x32 group of 5's time goes, eager and compiled (benchmarks/phases.py; default on)")
    phases.add_arguments(p)
    p.add_argument("--flops", action=argparse.BooleanOptionalAction, default=True,
                   help="the wide nets' update against this machine's sgemm rate (benchmarks/flops.py; default on)")
    flops.add_arguments(p)
    p.add_argument("--speedups", action=argparse.BooleanOptionalAction, default=True,
                   help="each speed-up's switch on and off (benchmarks/switches.py; default on)")
    switches.add_arguments(p)
    p.add_argument("--rss", action=argparse.BooleanOptionalAction, default=None,
                   help="run the evaluation and the memory probes in child processes and report their peak RSS "
                   "(default: on); --no-rss times the evaluation in this process")
    p.add_argument("--impls", default=",".join(IMPLS), help="training columns to run (default: all)")
    p.add_argument("--groups", help=f"replicate-group sizes timed at every width ({FULL['groups']}; '' for none)")
    p.add_argument("--groups-w32", help=f"replicate-group sizes timed at W=32 ({FULL['groups_w32']})")
    p.add_argument("--compile", default="false,true", help="peglab's compile modes, each timed beside the other "
                   "(default false,true: eager and compiled side by side)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as peglab's cells; 0: torch's "
                   "default)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the CSV and Markdown (default "
                   "benchmarks/results/)")
    p.add_argument("--child", help=argparse.SUPPRESS)  # internal: one measurement in a fresh process
    args = p.parse_args(argv)
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.widths = [int(w) for w in str(args.widths).split(",")]
    args.learning_seeds = [int(s) for s in str(args.learning_seeds).split(",")]
    args.impls = [i for i in IMPLS if i in args.impls.split(",")]
    args.compile = [m.strip().lower() == "true" for m in str(args.compile).split(",") if m.strip()]
    args.groups = [int(g) for g in str(args.groups).split(",") if g.strip()]
    args.groups_w32 = [int(g) for g in str(args.groups_w32).split(",") if g.strip()]
    if args.warmup < 1 or args.windows < 1 or args.iters_per_window < 1:
        p.error("--warmup, --windows and --iters-per-window must be >= 1")
    return args


def set_threads(threads: int) -> None:
    if threads > 0:
        torch.set_num_threads(threads)


def rss_mib() -> dict[str, float]:
    """This process's peak (VmHWM) and current (VmRSS) resident set, MiB.

    VmHWM, not getrusage's ru_maxrss: Linux carries the pre-exec high-water mark into a child's ru_maxrss, so a
    child spawned by a 400 MiB parent would report at least 400 MiB whatever it does itself.
    """
    out = {}
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmHWM", "VmRSS"):
                out["peak_rss_mib" if key == "VmHWM" else "rss_mib"] = int(value.split()[0]) / 1024
    except OSError:  # no procfs: the getrusage figure, an upper bound for a child
        out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def machine() -> dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    info = {"cpu": cpu, "cores": f"{os.cpu_count()} logical, {usable} usable", "python": platform.python_version(),
            "torch threads": str(torch.get_num_threads())}
    for pkg in ("torch", "torchrl", "tensordict", "stable-baselines3", "gymnasium", "numpy"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            info[pkg] = "not installed"
    return info


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


# ------------------------------------------------------------------------------------------------ training
def window_peglab(cfg, warmup: int, iters: int) -> float:
    """One window of peglab's real training loop (`run_cell`), timestamped by its per-iteration callback."""
    from peglab.jobs import run_cell
    from peglab.jobs.train import CellEvent

    stamps: list[float] = []

    def callback(event: CellEvent) -> None:
        stamps.append(time.perf_counter())
        if event.counters.iteration >= warmup + iters:
            raise WindowDone

    with tempfile.TemporaryDirectory(prefix="peglab-bench-") as tmp:
        try:
            run_cell(cfg, Path(tmp) / "cell", callback=callback)
        except WindowDone:
            pass
    if len(stamps) < warmup + iters:
        raise RuntimeError(f"the peglab cell ended after {len(stamps)} iterations, before its window")
    return throughput(stamps, warmup, iters, cfg.algo.frames_per_batch)


def window_reference(cfg, warmup: int, iters: int) -> float:
    from benchmarks.reference_ppo import ReferencePPO

    return throughput(ReferencePPO(cfg).train(warmup + iters), warmup, iters, cfg.algo.frames_per_batch)


def window_sb3(cfg, warmup: int, iters: int) -> float:
    from benchmarks import sb3_ppo

    model = sb3_ppo.make_ppo(cfg, cfg.seed)
    stamps = sb3_ppo.train_timed(model, warmup + iters, cfg.algo.frames_per_batch)
    return throughput(stamps, warmup, iters, cfg.algo.frames_per_batch)


WINDOWS = {"peglab": window_peglab, "reference": window_reference, "sb3": window_sb3}


def _mode_metric(metric: str, compiled: bool) -> str:
    return f"{metric}, compiled" if compiled else metric


def bench_training(args, impls: list[str], log) -> list[dict]:
    """Solo columns (peglab, reference, sb3) and, for each replicate-group size K, a row "training W=.., group of
    K" whose peglab column is the group's env-steps/s summed over its seeds and whose ratios set it against the
    solo peglab cell, the single-seed reference and SB3 of the same round (K solo runs one after another have
    the solo throughput: the group's ratio is what training K seeds in one process gains). peglab's windows run
    once per `--compile` mode (compile=false, compile=true), each round, so every row has a ", compiled" twin
    whose "vs eager" column is its ratio to the eager row of the same round; the compile itself falls in a
    window's warm-up iterations (the first window of a process; later windows reuse the graphs)."""
    rows = []
    for width in args.widths:
        sizes = args.groups_w32 if width == 32 else args.groups
        results: dict[str, list[float]] = {i: [] for i in impls if i != "peglab"}
        peglab: dict[bool, list[float]] = {m: [] for m in args.compile}
        groups: dict[tuple[int, bool], list[float]] = {(k, m): [] for k in sizes for m in args.compile}
        for r in range(args.windows):
            cfgs = {m: window_cfg(width, args.threads, r, args.warmup, args.iters_per_window,
                                  f"compile={str(m).lower()}") for m in args.compile}
            for impl in impls:  # round-robin: one window of each, then the next round
                if impl == "peglab":
                    for m in args.compile:
                        peglab[m].append(window_peglab(cfgs[m], args.warmup, args.iters_per_window))
                        log(f"  W={width} round {r + 1}/{args.windows} peglab{' compiled' if m else ''}: "
                            f"{peglab[m][-1]:,.0f} env-steps/s")
                    continue
                results[impl].append(WINDOWS[impl](cfgs[args.compile[0]], args.warmup, args.iters_per_window))
                log(f"  W={width} round {r + 1}/{args.windows} {impl}: {results[impl][-1]:,.0f} env-steps/s")
            for k, m in groups:
                groups[k, m].append(window_group(cfgs[m], args.warmup, args.iters_per_window, k))
                log(f"  W={width} round {r + 1}/{args.windows} group of {k}{' compiled' if m else ''}: "
                    f"{groups[k, m][-1]:,.0f} env-steps/s (summed over seeds)")
        metric = f"training W={width}"
        for impl, values in results.items():
            rows.append(dict(section="training", metric=metric, unit="env-steps/s", impl=impl, **summary(values)))

        def ratio_rows(metric: str, values: list[float], prefix: str, eager: list[float] | None,
                       solo: list[float] | None, results=results) -> None:
            rows.append(dict(section="training", metric=metric, unit="env-steps/s", impl="peglab", **summary(values)))
            for other in ("reference", "sb3"):
                if other in results:
                    rows.append(dict(section="training", metric=metric, unit="ratio", impl=f"{prefix}/{other}",
                                     **summary([v / o for v, o in zip(values, results[other], strict=True)])))
            if solo is not None:
                rows.append(dict(section="training", metric=metric, unit="ratio", impl="group/peglab",
                                 **summary([v / o for v, o in zip(values, solo, strict=True)])))
            if eager is not None:
                rows.append(dict(section="training", metric=metric, unit="ratio", impl="compiled/eager",
                                 **summary([v / o for v, o in zip(values, eager, strict=True)])))

        for m, values in peglab.items():
            ratio_rows(_mode_metric(metric, m), values, "peglab", peglab.get(False) if m else None, None)
        for (k, m), values in groups.items():
            gmetric = _mode_metric(f"training W={width}, group of {k} (summed over seeds)", m)
            ratio_rows(gmetric, values, "group", groups.get((k, False)) if m else None, peglab[m])
    return rows


# ------------------------------------------------------------------------------------------------ evaluation
@torch.inference_mode()
def eager_rollout(net: torch.nn.Module, env, *, n: int, horizon: int, seed: int, final_window: int = 5,
                  tail_window: int = 0) -> dict[str, torch.Tensor]:
    """The evaluation protocol in plain eager torch: the same trajectories, physics, metrics and failure tails as
    `peglab.evaluation.rollout.rollout` with [e, sigma] input (absolute commands), on `net(cat(e, sigma))`."""
    from peglab.envs.peg import PEG
    from peglab.envs.peg.sim import sample_trajectories
    from peglab.evaluation.failures import classify_tails, thresholds_for

    if env.action_mode != "absolute" or env.du_penalty != "norm":
        raise ValueError("eager_rollout implements absolute commands with the norm penalty (peglab's defaults)")
    t = sample_trajectories(env, n, torch.Generator().manual_seed(seed), "train", torch.device("cpu"))
    dt, w_du = float(env.dt), float(env.w_du)
    lo = torch.tensor([env.u_x_clip[0], env.u_z_clip[0]])
    hi = torch.tensor([env.u_x_clip[1], env.u_z_clip[1]])
    rate = dt / torch.stack([t["tau_x"], t["tau_z"]], -1)
    K1, K2, K_sur, goal_x, goal_f = t["K1"], t["K2"], t["K_sur"], t["x_d"], t["f_d"]

    def error(y: torch.Tensor) -> torch.Tensor:
        x, z = y[:, 0], y[:, 1]
        f = K_sur * torch.clamp(z - (K1 * torch.sin(x) + K2 * torch.cos(x)), max=0.0)
        return torch.stack([goal_x - x, goal_f - f], -1)

    y = torch.stack([t["x0"], t["z0"]], -1)
    e = error(y)
    sigma, u_prev = dt * e, y
    ret, ret_train, err_sum, abs_sum = torch.zeros(n), torch.zeros(n), torch.zeros(n), torch.zeros(n, 2)
    tail_window = min(tail_window, horizon)
    tail = torch.empty(n, tail_window, 2)
    train_h = min(env.train_horizon, horizon)
    for k in range(horizon):
        u = net(torch.cat([e, sigma], -1))
        y = y + rate * (torch.clamp(u, lo, hi) - y)
        e = error(y)
        r = -(torch.linalg.vector_norm(e, dim=-1) + w_du * torch.linalg.vector_norm(u - u_prev, dim=-1))
        sigma, u_prev = sigma + dt * e, u
        ret += r
        if k < train_h:
            ret_train += r
        if k >= horizon - tail_window:
            tail[:, k - (horizon - tail_window)] = e
        if k >= horizon - final_window:
            err_sum += torch.linalg.vector_norm(e, dim=-1)
            abs_sum += e.abs()
    out = {"final_error": err_sum / final_window, "final_e_x": abs_sum[:, 0] / final_window,
           "final_e_f": abs_sum[:, 1] / final_window, "return_train_horizon": ret_train, "return": ret}
    if tail_window:
        out["failure_class"] = classify_tails(tail, thresholds_for(PEG))
    return out


def _peglab_rollout(args, policy, cfg, replicas: int = 1, compile: bool = False, horizon: int | None = None) -> None:
    from peglab.evaluation.protocol import eval_seed
    from peglab.evaluation.rollout import rollout

    h = args.eval_h if horizon is None else horizon
    rollout(policy, cfg.env, n=args.eval_n, horizon=h, seed=eval_seed(cfg, "train"), distribution="train",
            integral_input=True, final_window=cfg.final_window, tail_window=min(cfg.scale.failure_window, h),
            replicas=replicas, compile=compile)


def eval_peglab(args, compile: bool = False) -> dict:
    from peglab.learning.policy import build_actor, mean_module

    cfg = compose_cfg(32, args.threads)
    torch.manual_seed(0)
    policy = mean_module(build_actor(cfg, torch.device("cpu")))
    if compile:  # the compile, untimed: a rollout of the same size, final_window steps long
        _peglab_rollout(args, policy, cfg, compile=True, horizon=cfg.final_window)
    start = rss_mib()
    t0 = time.perf_counter()
    _peglab_rollout(args, policy, cfg, compile=compile)
    return {"seconds": time.perf_counter() - t0, "start_rss_mib": start.get("rss_mib"), **rss_mib()}


def eval_peglab_compiled(args) -> dict:
    return eval_peglab(args, compile=True)


def eval_group(args, batched: bool | None = None, compile: bool = False) -> dict:
    """The evaluation rollouts of a replicate group of 5 policies as peglab.evaluation.protocol.evaluate_group runs them
    on this device (`batched` None): one batched rollout (GPU) or one rollout per policy (CPU)."""
    from peglab.config import solo
    from peglab.evaluation.protocol import batched_rollouts
    from peglab.learning.policy import build_group, gaussian_head

    cpu = torch.device("cpu")
    batched = batched_rollouts(cpu) if batched is None else batched
    cfg = compose_cfg(32, args.threads)
    group = build_group([solo(cfg, s) for s in range(5)], cpu)
    policies = [(gaussian_head(group.actor).mean, 5)] if batched else [(gaussian_head(a).mean, 1)
                                                                         for a in group.solo_actors]
    if compile:  # the compile, untimed (one graph serves every policy of the same shape)
        _peglab_rollout(args, policies[0][0], cfg, policies[0][1], compile=True, horizon=cfg.final_window)
    start = rss_mib()
    t0 = time.perf_counter()
    for policy, replicas in policies:
        _peglab_rollout(args, policy, cfg, replicas, compile=compile)
    return {"seconds": time.perf_counter() - t0, "start_rss_mib": start.get("rss_mib"), **rss_mib()}


def eval_group_compiled(args) -> dict:
    return eval_group(args, compile=True)


def eval_group_batched(args) -> dict:
    return eval_group(args, batched=True)


def eval_eager(args) -> dict:
    from benchmarks.reference_ppo import mlp

    cfg = compose_cfg(32, args.threads)
    torch.manual_seed(0)  # the same weights as peglab's actor mean at seed 0 (built first, same shapes)
    net = mlp(4, 2, cfg.net.actor, cfg.net.depth)
    start = rss_mib()
    t0 = time.perf_counter()
    eager_rollout(net, cfg.env, n=args.eval_n, horizon=args.eval_h, seed=cfg.eval_seed,  # = eval_seed(cfg, "train")
                  final_window=cfg.final_window, tail_window=cfg.scale.failure_window)
    return {"seconds": time.perf_counter() - t0, "start_rss_mib": start.get("rss_mib"), **rss_mib()}


def train_cell_rss(args) -> dict:
    """A real W=32 cell: 16 episodes (32 iterations), then an evaluation mark with the audit, and its checkpoint."""
    from peglab.jobs import run_cell

    cfg = compose_cfg(32, args.threads, "scale=tiny", "scale.episodes=16", "scale.checkpoint_marks=[16]",
                      "scale.eval_marks=[16]")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="peglab-bench-") as tmp:
        run_cell(cfg, Path(tmp) / "cell")
    return {"seconds": time.perf_counter() - t0, **rss_mib()}


def train_group_rss(args) -> dict:
    """A real W=32 group of 5 seeds: as train_cell_rss, every seed in one process."""
    from peglab.config import solo
    from peglab.jobs import run_group

    cfg = compose_cfg(32, args.threads, "scale=tiny", "scale.episodes=16", "scale.checkpoint_marks=[16]",
                      "scale.eval_marks=[16]")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="peglab-bench-") as tmp:
        run_group([solo(cfg, s) for s in range(5)], [Path(tmp) / f"seed{s}" for s in range(5)])
    return {"seconds": time.perf_counter() - t0, **rss_mib()}


def train_reference_rss(args) -> dict:
    from benchmarks.reference_ppo import ReferencePPO

    cfg = compose_cfg(32, args.threads)
    t0 = time.perf_counter()
    ReferencePPO(cfg).train(32)
    return {"seconds": time.perf_counter() - t0, **rss_mib()}


def audit_once(args) -> float:
    from peglab.evaluation.protocol import audit_bounds, audit_seed
    from peglab.learning.policy import build_actor, mean_module
    from peglab.stability.audit import audit_policy

    cfg = compose_cfg(32, args.threads, f"audit.samples={args.audit_samples}")
    torch.manual_seed(0)
    policy = mean_module(build_actor(cfg, torch.device("cpu")))
    t0 = time.perf_counter()
    audit_policy(policy, cfg.env, cfg.audit, integral_input=True, bounds=audit_bounds(cfg), distribution="train",
                 seed=audit_seed(cfg, "train"), device="cpu")
    return time.perf_counter() - t0


CHILDREN = {"eval-peglab": eval_peglab, "eval-eager": eval_eager, "eval-group": eval_group,
            "eval-group-batched": eval_group_batched, "eval-peglab-compiled": eval_peglab_compiled,
            "eval-group-compiled": eval_group_compiled,
            "train-cell": train_cell_rss, "train-group": train_group_rss, "train-reference": train_reference_rss}


def run_child(kind: str, args) -> dict:
    """One measurement in a fresh Python process (its own peak RSS); returns the JSON it prints last."""
    cmd = [sys.executable, "-m", "benchmarks.bench", "--child", kind, "--threads", str(args.threads),
           "--eval-n", str(args.eval_n), "--eval-h", str(args.eval_h)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(":"))
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child {kind} failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_evaluation(args, log) -> list[dict]:
    rows = []
    size = f"evaluation {args.eval_n}x{args.eval_h}, W=32"
    times: dict[str, list[float]] = {"peglab": [], "eager": [], "compiled": []}
    peaks: dict[str, list[float]] = {"peglab": [], "eager": [], "compiled": []}
    for r in range(args.eval_repeats):
        for impl, kind in (("peglab", "eval-peglab"), ("eager", "eval-eager"), ("compiled", "eval-peglab-compiled")):
            res = run_child(kind, args) if args.rss else CHILDREN[kind](args)
            times[impl].append(res["seconds"])
            peaks[impl].append(res["peak_rss_mib"])
            log(f"  {size} run {r + 1}/{args.eval_repeats} {impl}: {res['seconds']:.2f} s"
                + (f", peak RSS {res['peak_rss_mib']:.0f} MiB" if args.rss else ""))
    ratios = [p / e for p, e in zip(times["peglab"], times["eager"], strict=True)]
    for impl, name in (("peglab", "peglab"), ("eager", "reference")):
        rows.append(dict(section="evaluation", metric=size, unit="s", impl=name, **summary(times[impl])))
    rows.append(dict(section="evaluation", metric=size, unit="ratio", impl="peglab/reference", **summary(ratios)))
    csize = f"{size}, compiled"
    rows.append(dict(section="evaluation", metric=csize, unit="s", impl="peglab", **summary(times["compiled"])))
    rows.append(dict(section="evaluation", metric=csize, unit="ratio", impl="peglab/reference", **summary(
        [c / e for c, e in zip(times["compiled"], times["eager"], strict=True)])))
    rows.append(dict(section="evaluation", metric=csize, unit="ratio", impl="compiled/eager", **summary(
        [p / c for p, c in zip(times["peglab"], times["compiled"], strict=True)])))  # the speed-up
    group_peaks = []
    for kind, how in (("eval-group", "as peglab runs it here (CPU: one rollout per policy)"),
                      ("eval-group-compiled", "compiled, one rollout per policy"),
                      ("eval-group-batched", "in one batched rollout (the GPU path)")):
        group_times = []
        for r in range(args.eval_repeats):  # a group of 5 policies against one policy's time
            res = run_child(kind, args) if args.rss else CHILDREN[kind](args)
            group_times.append(res["seconds"])
            group_peaks.append(res["peak_rss_mib"])
            log(f"  {size}, group of 5 {how} run {r + 1}/{args.eval_repeats}: {res['seconds']:.2f} s")
        gsize = f"{size}, group of 5 policies {how}"
        rows.append(dict(section="evaluation", metric=gsize, unit="s", impl="peglab", **summary(group_times)))
        one = times["compiled"] if kind == "eval-group-compiled" else times["peglab"]  # one policy, same mode
        rows.append(dict(section="evaluation", metric=gsize, unit="ratio", impl="group/peglab", **summary(
            [g / p for g, p in zip(group_times, one, strict=True)])))
    gsize = f"{size}, group of 5 policies"
    if args.rss:
        for impl, name in (("peglab", "peglab"), ("eager", "reference")):
            rows.append(dict(section="memory", metric=f"peak RSS, {size}", unit="MiB", impl=name,
                             **summary(peaks[impl])))
        metric = ("peak RSS, training W=32 (peglab: a 16-episode cell with its evaluation mark and audit; "
                  "reference: 32 iterations)")
        for impl, kind in (("peglab", "train-cell"), ("reference", "train-reference")):
            res = run_child(kind, args)
            log(f"  peak RSS, training W=32, {impl}: {res['peak_rss_mib']:.0f} MiB ({res['seconds']:.1f} s)")
            rows.append(dict(section="memory", metric=metric, unit="MiB", impl=impl, **summary([res["peak_rss_mib"]])))
        res = run_child("train-group", args)
        log(f"  peak RSS, training W=32, group of 5: {res['peak_rss_mib']:.0f} MiB ({res['seconds']:.1f} s)")
        rows.append(dict(section="memory", metric="peak RSS, training W=32, a group of 5 seeds (as the cell above)",
                         unit="MiB", impl="peglab", **summary([res["peak_rss_mib"]])))
        rows.append(dict(section="memory", metric=f"peak RSS, {gsize}", unit="MiB", impl="peglab",
                         **summary(group_peaks)))
    audits = []
    for r in range(args.audit_repeats):
        audits.append(audit_once(args))
        log(f"  audit {args.audit_samples} samples run {r + 1}/{args.audit_repeats}: {audits[-1]:.2f} s")
    rows.append(dict(section="audit", metric=f"audit, {args.audit_samples} samples (one distribution)", unit="s",
                     impl="peglab", **summary(audits)))
    return rows


# ------------------------------------------------------------------------------------------------ learning
def final_return(returns: list[float], num_envs: int) -> float:
    """Mean return of the last `num_envs` finished episodes (the last round of the parallel envs)."""
    last = returns[-num_envs:]
    return sum(last) / len(last)


def learning_peglab(cfg) -> list[float]:
    from peglab import names
    from peglab.jobs import run_cell

    with tempfile.TemporaryDirectory(prefix="peglab-bench-") as tmp:
        run_cell(cfg, Path(tmp) / "cell")
        with open(Path(tmp) / "cell" / names.CURVE_FILE, newline="") as f:
            return [float(r["value"]) for r in csv.DictReader(f) if r["metric"] == names.TRAIN_RETURN]


def learning_group(cfgs) -> list[list[float]]:
    """Each seed's training returns when all of `cfgs` train as one replicate group."""
    from peglab import names
    from peglab.jobs import run_group

    with tempfile.TemporaryDirectory(prefix="peglab-bench-") as tmp:
        dirs = [Path(tmp) / f"seed{c.seed}" for c in cfgs]
        run_group(cfgs, dirs)
        out = []
        for d in dirs:
            with open(d / names.CURVE_FILE, newline="") as f:
                out.append([float(r["value"]) for r in csv.DictReader(f) if r["metric"] == names.TRAIN_RETURN])
        return out


def learning_reference(cfg) -> list[float]:
    from benchmarks.reference_ppo import ReferencePPO

    ref = ReferencePPO(cfg)
    while len(ref.episode_returns) < cfg.scale.episodes:
        ref.iteration()
    return ref.episode_returns[: cfg.scale.episodes]


def bench_learning(args, log) -> list[dict]:
    E = args.learning_episodes
    finals: dict[str, list[float]] = {"peglab": [], "reference": []}
    for seed in args.learning_seeds:
        cfg = compose_cfg(32, args.threads, f"seed={seed}", f"scale.episodes={E}", "scale.checkpoint_marks=[]",
                          "scale.eval_marks=[]")
        for impl, fn in (("peglab", learning_peglab), ("reference", learning_reference)):
            finals[impl].append(final_return(fn(cfg), cfg.env.num_envs))
            log(f"  learning seed {seed} {impl}: return {finals[impl][-1]:.1f} after {E} episodes")
    from peglab.config import solo

    cfgs = [solo(cfg, s) for s in args.learning_seeds]
    finals["group"] = [final_return(r, cfg.env.num_envs) for r in learning_group(cfgs)]
    for seed, v in zip(args.learning_seeds, finals["group"], strict=True):
        log(f"  learning seed {seed} in a group of {len(cfgs)}: return {v:.1f} after {E} episodes")
    metric = (f"training return after {E} episodes, W=32 (mean of the last {cfg.env.num_envs} episodes; "
              f"seeds {','.join(map(str, args.learning_seeds))})")
    diffs = [p - r for p, r in zip(finals["peglab"], finals["reference"], strict=True)]
    # seeds are the unit of replication: their mean with the min-max
    rows = [dict(section="learning", metric=metric, unit="return", impl=impl, **summary(v, "mean"))
            for impl, v in finals.items() if impl != "group"]
    rows.append(dict(section="learning", metric=metric, unit="difference", impl="peglab-reference",
                     **summary(diffs, "mean")))
    gdiffs = [g - p for g, p in zip(finals["group"], finals["peglab"], strict=True)]
    rows.append(dict(section="learning", metric=metric + ", each seed in one group", unit="return", impl="peglab",
                     **summary(finals["group"], "mean")))
    rows.append(dict(section="learning", metric=metric + ", each seed in one group", unit="difference",
                     impl="group-solo", **summary(gdiffs, "mean")))
    return rows


# ------------------------------------------------------------------------------------------------ report
def markdown(rows: list[dict], info: dict[str, str], notes: list[str]) -> str:
    columns = ("peglab", "reference", "sb3", "peglab/reference", "peglab/sb3", "vs eager")
    group_columns = {"group/reference": "peglab/reference", "group/sb3": "peglab/sb3"}
    lines = ["# peglab benchmark", "", *(f"- {k}: {v}" for k, v in info.items()), "",
             "| measurement | unit | " + " | ".join(columns) + " |", "|---" * (len(columns) + 2) + "|"]
    metrics = list(dict.fromkeys(r["metric"] for r in rows))
    for metric in metrics:
        group = {r["impl"]: r for r in rows if r["metric"] == metric}
        unit = next(r["unit"] for r in group.values() if r["unit"] not in ("ratio", "difference"))
        cells = [cell_text(group.get(c)) for c in columns]
        if "peglab-reference" in group:
            cells[3] = "diff " + cell_text(group["peglab-reference"])
        if "group-solo" in group:  # each seed in a group against its solo run
            cells[3] = "group - solo " + cell_text(group["group-solo"])
        for name, col in group_columns.items():
            if name in group:
                cells[columns.index(col)] = cell_text(group[name])
        if "group/peglab" in group:  # the gain over a solo cell, in the reference column's place
            cells[1] = "vs solo " + cell_text(group["group/peglab"])
        if "compiled/eager" in group:
            cells[5] = cell_text(group["compiled/eager"])
        lines.append(f"| {metric} | {unit} | " + " | ".join(cells) + " |")
    lines += ["", "Training: env-steps/s, median (min–max) over windows; ratios are per round (peglab / other "
              "throughput: higher is better for peglab). reference = benchmarks/reference_ppo.py (pure-torch PPO) for "
              "training, benchmarks.bench.eager_rollout (eager torch) for the evaluation, whose ratio is peglab / "
              "eager time (lower is better). vs eager: a compiled row against its eager twin of the same round "
              "(training: throughput ratio, higher is better; evaluation: eager / compiled time). Learning: mean "
              "(min–max) over seeds.", *notes]
    return "\n".join(lines) + "\n"


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["section", "metric", "impl", "unit", "stat", "center", "min", "max", "n", "values"])
        for r in rows:
            w.writerow([r["section"], r["metric"], r["impl"], r["unit"], r["stat"], r["center"], r["min"], r["max"],
                        r["n"], " ".join(f"{v:.6g}" for v in r["values"])])


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    set_threads(args.threads)
    if args.child:
        print(json.dumps(CHILDREN[args.child](args)))
        return {}

    def log(msg: str) -> None:
        print(msg, flush=True)

    from benchmarks import sb3_ppo

    notes = []
    impls = list(args.impls)
    if "sb3" in impls and not sb3_ppo.AVAILABLE:
        impls.remove("sb3")
        notes.append(f"Column sb3 skipped: {sb3_ppo.MISSING}.")
        log(f"peglab bench: column sb3 skipped: {sb3_ppo.MISSING}")
    started = datetime.now(UTC)
    load_start = loadavg()
    settings = {k: v for k, v in vars(args).items() if k not in ("child", "out")}
    log(f"peglab bench: {json.dumps(settings, default=str)}")
    rows: list[dict] = []
    t0 = time.perf_counter()
    log("training throughput (round-robin windows):")
    rows += bench_training(args, impls, log)
    log("evaluation, memory, audit:")
    rows += bench_evaluation(args, log)
    if args.phases:
        log("phases (benchmarks/phases.py):")
        rows += phases.bench_phases(args, log)
    if args.flops:
        log("the update against the matmul limit (benchmarks/flops.py):")
        rows += flops.bench_flops(args, log)
    if args.speedups:
        log("each speed-up on and off (benchmarks/switches.py):")
        rows += switches.bench_speedups(args, log)
    if args.learning:
        log("learning regression:")
        rows += bench_learning(args, log)
    info = {"date": started.strftime("%Y-%m-%d %H:%M UTC"), **machine(),
            "load average (start, end)": f"{load_start}; {loadavg()}", "wall time": f"{time.perf_counter() - t0:.0f} s",
            "settings": ", ".join(f"{k}={v}" for k, v in settings.items())}
    table = markdown([r for r in rows if r["section"] not in ("phases", "flops", "speedups")], info, notes)
    if args.phases:
        table += "\n## Where a group's time goes (benchmarks/phases.py)\n\n" + phases.markdown(rows)
    if args.flops:
        table += "\n## The update against the matmul limit (benchmarks/flops.py)\n\n" + flops.markdown(rows)
    if args.speedups:
        table += "\n## Each speed-up on and off (benchmarks/switches.py)\n\n" + switches.markdown(rows)
    print("\n" + table)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"bench-{started.strftime('%Y%m%d-%H%M%S')}"
    md_path, csv_path = stem.with_suffix(".md"), stem.with_suffix(".csv")
    md_path.write_text(table)
    write_csv(csv_path, rows)
    log(f"peglab bench: wrote {md_path} and {csv_path}")
    return {"rows": rows, "table": table, "markdown": md_path, "csv": csv_path, "impls": impls, "info": info}


if __name__ == "__main__":
    main()
