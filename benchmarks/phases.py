"""Where a replicate group's training time goes, eager against compiled: `python -m benchmarks.phases [options]`
(and a section of `make bench`).

A group of `--group` seeds at 3x`--width` runs peglab's real training path (`peglab.jobs.run_group`) for `--warmup`
+ `--iters` iterations, eager and compiled (`compile=false|true`) in alternating rounds (`--rounds`), with three
phases timed from outside the code they time: collection (each batch the Collector yields), the PPO update
(`peglab.learning.ppo.ppo_update`: GAE excluded, every epoch and minibatch included) and the rest of an iteration
(GAE, health checks, curve rows, progress). Each is reported in ms per 1000 frames (summed over the seeds), the
median over rounds, with the iteration's total; then the evaluation of the group's policies (`--eval-n` x
`--eval-h`, one policy after the other as a CPU group runs them, compiled after a two-step warm-up rollout so that
its compile is not timed) in seconds and against one policy's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.common import WindowDone, cell_text, compose_cfg, summary, window_cfg


def phase_window(width: int, group: int, compile: bool, warmup: int, iters: int, *extra: str,
                 switches=None) -> dict[str, float]:
    """One window of a group's training (`extra` overrides, the speed-ups' `switches` if given): ms per 1000
    frames of its collection, its update, the rest and the whole iteration."""
    import dataclasses

    import peglab.jobs.train as train
    import peglab.learning.ppo as ppo
    from peglab.config import solo
    from peglab.jobs import run_group

    cfg = window_cfg(width, 1, 0, warmup, iters, f"compile={str(compile).lower()}", *extra)
    if switches is not None:
        cfg = dataclasses.replace(cfg, speedups=switches)
    spent = {"collection": 0.0, "update": 0.0}
    stamps: list[float] = []
    real_update, real_collector = ppo.ppo_update, train.Collector

    class TimedCollector(real_collector):
        def iterator(self):
            it = super().iterator()
            while True:
                t0 = time.perf_counter()
                batch = next(it)
                if len(stamps) >= warmup:
                    spent["collection"] += time.perf_counter() - t0
                yield batch

    def timed_update(*args, **kwargs):
        t0 = time.perf_counter()
        out = real_update(*args, **kwargs)
        if len(stamps) >= warmup:
            spent["update"] += time.perf_counter() - t0
        return out

    def callback(event) -> None:
        stamps.append(time.perf_counter())
        if event.counters.iteration >= warmup + iters:
            raise WindowDone

    ppo.ppo_update, train.Collector = timed_update, TimedCollector
    try:
        with tempfile.TemporaryDirectory(prefix="peglab-phases-") as tmp:
            try:
                run_group([solo(cfg, s) for s in range(group)], [Path(tmp) / f"seed{s}" for s in range(group)],
                          callback=callback)
            except WindowDone:
                pass
    finally:
        ppo.ppo_update, train.Collector = real_update, real_collector
    total = stamps[warmup + iters - 1] - stamps[warmup - 1]
    kframes = iters * cfg.algo.frames_per_batch * group / 1000
    out = {k: 1000 * v / kframes for k, v in spent.items()}
    out["rest"] = 1000 * total / kframes - out["collection"] - out["update"]
    out["total"] = 1000 * total / kframes
    return out


def _evaluation(width: int, group: int, n: int, h: int, compile: bool) -> tuple[float, float]:
    """(one policy's rollout, the group's rollouts one after the other), seconds, compile excluded."""
    from peglab.config import solo
    from peglab.evaluation.protocol import eval_seed
    from peglab.evaluation.rollout import rollout
    from peglab.learning.policy import build_group, gaussian_head

    cfg = compose_cfg(width, 1)
    g = build_group([solo(cfg, s) for s in range(group)], torch.device("cpu"))
    policies = [gaussian_head(a).mean for a in g.solo_actors]

    def run(policy, horizon):
        rollout(policy, cfg.env, n=n, horizon=horizon, seed=eval_seed(cfg, "train"), distribution="train",
                integral_input=True, final_window=cfg.final_window, tail_window=min(cfg.scale.failure_window, horizon),
                compile=compile)

    run(policies[0], cfg.final_window)  # the warm-up: its compile (two graphs: the first step's strides) untimed
    times = []
    for p in policies:
        t0 = time.perf_counter()
        run(p, h)
        times.append(time.perf_counter() - t0)
    return times[0], sum(times)


def bench_phases(args, log) -> list[dict]:
    width, group, rounds = args.phase_width, args.phase_group, args.phase_rounds
    n, h = args.phase_eval_n, args.phase_eval_h
    rows = []
    per_mode: dict[bool, list[dict[str, float]]] = {False: [], True: []}
    for r in range(rounds):
        for mode in (False, True):
            res = phase_window(width, group, mode, args.phase_warmup, args.phase_iters)
            per_mode[mode].append(res)
            log(f"  phases W={width} group of {group} {'compiled' if mode else 'eager'} round {r + 1}/{rounds}: "
                + ", ".join(f"{k} {v:.1f}" for k, v in res.items()) + " ms per 1000 frames")
    metric = f"phases, training W={width}, group of {group}"
    for mode, results in per_mode.items():
        for phase in ("collection", "update", "rest", "total"):
            rows.append(dict(section="phases", metric=f"{metric}: {phase}", unit="ms/1000 frames",
                             impl="compiled" if mode else "eager", **summary([x[phase] for x in results])))
    for phase in ("collection", "update", "rest", "total"):
        ratios = [e[phase] / c[phase] for e, c in zip(per_mode[False], per_mode[True], strict=True)]
        rows.append(dict(section="phases", metric=f"{metric}: {phase}", unit="ratio", impl="eager/compiled",
                         **summary(ratios)))
    evals = {False: [], True: []}
    for r in range(args.phase_eval_repeats):
        for mode in (False, True):
            evals[mode].append(_evaluation(width, group, n, h, mode))
            one, all_ = evals[mode][-1]
            log(f"  evaluation {n}x{h} {'compiled' if mode else 'eager'} run {r + 1}: one policy {one:.2f} s, "
                f"{group} policies {all_:.2f} s")
    emetric = f"phases, evaluation {n}x{h}, W={width}"
    for mode, res in evals.items():
        impl = "compiled" if mode else "eager"
        rows.append(dict(section="phases", metric=f"{emetric}: one policy", unit="s", impl=impl,
                         **summary([one for one, _ in res])))
        rows.append(dict(section="phases", metric=f"{emetric}: {group} policies", unit="s", impl=impl,
                         **summary([a for _, a in res])))
        rows.append(dict(section="phases", metric=f"{emetric}: {group} policies / one", unit="ratio", impl=impl,
                         **summary([a / one for one, a in res])))
    rows.append(dict(section="phases", metric=f"{emetric}: one policy", unit="ratio", impl="eager/compiled",
                     **summary([e[0] / c[0] for e, c in zip(evals[False], evals[True], strict=True)])))
    return rows


def markdown(rows: list[dict]) -> str:
    """The phases as their own table: eager, compiled and the ratio, one row per measurement."""
    lines = ["| phase | unit | eager | compiled | eager/compiled |", "|---|---|---|---|---|"]
    for metric in dict.fromkeys(r["metric"] for r in rows if r["section"] == "phases"):
        by = {r["impl"]: r for r in rows if r["metric"] == metric}
        unit = next((r["unit"] for r in by.values() if r["impl"] != "eager/compiled"), "ratio")
        lines.append(f"| {metric.removeprefix('phases, ')} | {unit} | {cell_text(by.get('eager'))} | "
                     f"{cell_text(by.get('compiled'))} | {cell_text(by.get('eager/compiled'))} |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--phase-width", type=int, default=32, help="phases: network width (default 32)")
    p.add_argument("--phase-group", type=int, default=5, help="phases: seeds in the group (default 5)")
    p.add_argument("--phase-rounds", type=int, default=3, help="phases: eager/compiled rounds (default 3)")
    p.add_argument("--phase-iters", type=int, default=4, help="phases: timed iterations a window (default 4)")
    p.add_argument("--phase-warmup", type=int, default=2, help="phases: untimed iterations first (default 2)")
    p.add_argument("--phase-eval-n", type=int, default=2000, help="phases: evaluation trajectories (default 2000)")
    p.add_argument("--phase-eval-h", type=int, default=2000, help="phases: evaluation steps (default 2000)")
    p.add_argument("--phase-eval-repeats", type=int, default=3, help="phases: evaluation runs per mode (default 3)")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.phases", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = bench_phases(args, lambda m: print(m, flush=True))
    print(f"median (min-max) of {args.phase_rounds} rounds\n")
    print(markdown(rows))


if __name__ == "__main__":
    main()
