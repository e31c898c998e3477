"""Each speed-up's switch of peglab (peglab.runtime.speedups) on and off, side by side: `python -m benchmarks.switches
[options]` (and a section of `make bench`).

For every switch, training windows of a replicate group (`run_group`, `--speedups-group` seeds in one process,
3x`--speedups-width`, 16 envs x 128 steps per seed and batch) run with every speed-up on and with that one off, and
a pair with all of them off (the plain path throughout); each window times `--speedups-iters` iterations after
`--speedups-warmup` untimed ones (no evaluation, audit or checkpoint inside), split into phases as
benchmarks/phases.py splits them (collection, update, the rest; ms per 1000 frames summed over seeds). Each switch
is reported at the phase where it acts (`PHASE`) and over the whole iteration. Its workload is where the switch
acts: ppo_tc eager for most, C-PPO for `weight_cache`, ppo_tc compiled for `trusted_guards` (a compiled window's
first iterations compile: the warm-up takes them). A round runs, for each switch in turn, its all-on window and its
switch-off window back to back (on first in odd rounds, off first in even ones, so that drift cancels); the speed-up
is the pair's switch-off time over its all-on time (> 1: the speed-up pays), the median (min-max) over
`--speedups-rounds` rounds.
"""

from __future__ import annotations

import argparse

from benchmarks.common import summary
from benchmarks.phases import phase_window

# the phase of an iteration where each switch acts (benchmarks/phases.py's split); the others act in both
PHASE = {"fused_adam": "update", "head_log_prob": "update", "shared_loss_params": "update",
         "no_explained_variance": "update", "trusted_guards": "update", "untracked_trajectories": "collection",
         "fused_exploration": "collection", "weight_cache": "collection", "unchecked_tensordicts": "collection"}
# the workload each switch is measured on: (algo, compile)
WORKLOADS = {"weight_cache": ("cppo", False), "trusted_guards": ("ppo_tc", True)}
DEFAULT_WORKLOAD = ("ppo_tc", False)
ALL_OFF = "all (the plain path)"  # on ppo_tc eager, where weight_cache and trusted_guards do not act


def workload(name: str) -> tuple[str, bool]:
    return WORKLOADS.get(name, DEFAULT_WORKLOAD)


def _label(algo: str, compiled: bool, width: int, k: int) -> str:
    return f"{algo} 3x{width}, group of {k}, {'compiled' if compiled else 'eager'}"


def bench_speedups(args, log) -> list[dict]:
    """The section's rows: per switch (and all of them) its throughput on and off and their ratio per round."""
    from peglab.runtime import speedups

    names = [n for n in (args.speedups_names.split(",") if args.speedups_names else speedups.NAMES) if n]
    for n in names:
        speedups.check_name(n)
    width, k, warmup, iters = args.speedups_width, args.speedups_group, args.speedups_warmup, args.speedups_iters
    if warmup < 1 or iters < 1:
        raise ValueError(f"--speedups-warmup {warmup} and --speedups-iters {iters}: each must be >= 1 (a window's "
                         "throughput runs from the end of its warm-up)")
    cases = [(n, workload(n), speedups.only_off(n)) for n in names] + [(ALL_OFF, DEFAULT_WORKLOAD, speedups.all_off())]

    def window(load: tuple[str, bool], switches) -> dict[str, float]:
        algo, compiled = load
        return phase_window(width, k, compiled, warmup, iters, f"algo={algo}", switches=switches)

    on: dict[str, list[dict]] = {n: [] for n, _, _ in cases}
    off: dict[str, list[dict]] = {n: [] for n, _, _ in cases}
    for r in range(args.speedups_rounds):
        for n, w, switches in cases:  # a pair of windows back to back, in alternating order: drift cancels
            for is_on in ((True, False) if r % 2 == 0 else (False, True)):
                (on if is_on else off)[n].append(window(w, speedups.Speedups() if is_on else switches))
        log(f"  speedups round {r + 1}/{args.speedups_rounds}: " + ", ".join(
            f"{n} {off[n][-1][PHASE.get(n, 'total')] / on[n][-1][PHASE.get(n, 'total')]:.2f}x" for n, _, _ in cases))
    rows = []
    for n, w, _ in cases:
        phase = PHASE.get(n, "total")
        common = dict(section="speedups", metric=n, workload=_label(*w, width, k), phase=phase,
                      exact="" if n == ALL_OFF else speedups.BY_NAME[n].exact)
        for part, column in ((phase, "phase"), ("total", "iteration")):
            ratios = [b[part] / a[part] for a, b in zip(on[n], off[n], strict=True)]
            rows.append(dict(common, impl=f"{column} off / on", unit="ratio", **summary(ratios)))
        rows.append(dict(common, impl="on", unit="ms / 1000 frames", **summary([a[phase] for a in on[n]])))
        rows.append(dict(common, impl="off", unit="ms / 1000 frames", **summary([b[phase] for b in off[n]])))
    return rows


COLUMNS = ("on", "off", "phase off / on", "iteration off / on")


def markdown(rows: list[dict]) -> str:
    """The section as its own table: one row per switch."""
    from benchmarks.common import cell_text
    from peglab.runtime import speedups

    rows = [r for r in rows if r["section"] == "speedups"]
    if not rows:
        return ""
    lines = ["The time of the phase where each switch acts (ms per 1000 frames, summed over the group's seeds) "
             "with every speed-up on and with the switch off; off / on: the speed-up, the median (min–max) of the "
             "rounds' ratios, at that phase and over the whole iteration. Exact: the same bits on and off "
             "(tests/test_speedups.py).", "",
             "| switch | off runs | workload | phase | on | off | phase off / on | iteration off / on | exact |",
             "|---|---|---|---|---|---|---|---|---|"]
    for metric in dict.fromkeys(r["metric"] for r in rows):
        by = {r["impl"]: r for r in rows if r["metric"] == metric}
        first = by["on"]  # the switch's phase and workload
        plain = speedups.BY_NAME[metric].plain if metric in speedups.BY_NAME else \
            "every plain path (weight_cache and trusted_guards do not act on this workload)"
        exact = {True: "yes", False: "no (float order)", "": ""}[first["exact"]]
        lines.append(f"| `{metric}` | {plain} | {first['workload']} | {first['phase']} | "
                     + " | ".join(cell_text(by.get(c)) for c in COLUMNS) + f" | {exact} |")
    return "\n".join(lines) + "\n"


DEFAULTS = dict(speedups_width=32, speedups_group=5, speedups_rounds=4, speedups_iters=3, speedups_warmup=2)
QUICK = dict(DEFAULTS, speedups_group=2, speedups_rounds=1, speedups_iters=2, speedups_warmup=1)  # bench --quick


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = DEFAULTS
    p.add_argument("--speedups-names", default="", help="switches to measure, comma-separated (default: all)")
    p.add_argument("--speedups-width", type=int, help=f"the nets' width (3xW; default {d['speedups_width']})")
    p.add_argument("--speedups-group", type=int, help=f"seeds of the group (default {d['speedups_group']})")
    p.add_argument("--speedups-rounds", type=int, help=f"rounds over the switches (default {d['speedups_rounds']})")
    p.add_argument("--speedups-iters", type=int, help=f"timed iterations per window ({d['speedups_iters']})")
    p.add_argument("--speedups-warmup", type=int, help=f"untimed iterations per window, >= 1 ({d['speedups_warmup']})")


def main(argv: list[str] | None = None) -> None:
    import torch

    p = argparse.ArgumentParser(prog="python -m benchmarks.switches", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    for key, value in DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    torch.set_num_threads(1)
    print(markdown(bench_speedups(args, print)))


if __name__ == "__main__":
    main()
