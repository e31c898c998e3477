"""Each speed-up of peglab (peglab.runtime.speedups) on and off, side by side: `python -m benchmarks.speedups [options]`
(and a section of `make bench`).

For every switch a training window of a replicate group (`run_group`, `--speedups-group` seeds in one process,
3x`--speedups-width`, 16 envs x 128 steps per seed and batch) runs with every speed-up on and with that one off,
and one with all of them off (the plain path throughout); each window times `--speedups-iters` iterations after
`--speedups-warmup` untimed ones (no evaluation, audit or checkpoint inside). Its workload is where the switch acts:
ppo_tc eager for most, C-PPO for `weight_cache`, ppo_tc compiled for `trusted_guards` (a compiled window's first
iterations compile: the warm-up takes them). A round runs, for each switch in turn, its all-on window and its
switch-off window back to back (on first in odd rounds, off first in even ones, so that drift cancels); the
speed-up of a switch is the pair's all-on throughput over its switch-off one (> 1: the speed-up pays), the median
(min-max) over `--speedups-rounds` rounds.
"""

from __future__ import annotations

import argparse
import dataclasses

from benchmarks.common import summary, window_cfg, window_group

# the workload each switch is measured on: (algo, compile)
WORKLOADS = {"weight_cache": ("cppo", False), "trusted_guards": ("ppo_tc", True)}
DEFAULT_WORKLOAD = ("ppo_tc", False)
ALL_OFF = "all (the plain path)"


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
    cases = [(n, workload(n), speedups.only_off(n)) for n in names] + [(ALL_OFF, DEFAULT_WORKLOAD, speedups.all_off())]

    def window(load: tuple[str, bool], switches) -> float:
        algo, compiled = load
        cfg = window_cfg(width, 1, 0, warmup, iters, f"algo={algo}", f"compile={str(compiled).lower()}")
        return window_group(dataclasses.replace(cfg, speedups=switches), warmup, iters, k)

    on: dict[str, list[float]] = {n: [] for n, _, _ in cases}
    off: dict[str, list[float]] = {n: [] for n, _, _ in cases}
    for r in range(args.speedups_rounds):
        for n, w, switches in cases:  # a pair of windows back to back, in alternating order: drift cancels
            for is_on in ((True, False) if r % 2 == 0 else (False, True)):
                (on if is_on else off)[n].append(window(w, speedups.Speedups() if is_on else switches))
        log(f"  speedups round {r + 1}/{args.speedups_rounds}: " + ", ".join(
            f"{n} {on[n][-1] / off[n][-1]:.2f}x" for n, _, _ in cases))
    rows = []
    for n, w, _ in cases:
        ratios = [a / b for a, b in zip(on[n], off[n], strict=True)]
        common = dict(section="speedups", metric=n, workload=_label(*w, width, k),
                      exact="" if n == ALL_OFF else speedups.BY_NAME[n].exact)
        rows.append(dict(common, impl="on", unit="env-steps/s", **summary(on[n])))
        rows.append(dict(common, impl="off", unit="env-steps/s", **summary(off[n])))
        rows.append(dict(common, impl="on / off", unit="ratio", **summary(ratios)))
    return rows


COLUMNS = ("on", "off", "on / off")


def markdown(rows: list[dict]) -> str:
    """The section as its own table: one row per switch."""
    from benchmarks.common import cell_text
    from peglab.runtime import speedups

    rows = [r for r in rows if r["section"] == "speedups"]
    if not rows:
        return ""
    lines = ["Throughput (env-steps/s summed over the group's seeds) with every speed-up on and with the switch "
             "off; on / off: the speed-up, the median (min–max) of the rounds' ratios. Exact: the same bits on and "
             "off (tests/test_speedups.py).", "",
             "| switch | off runs | workload | on | off | on / off | exact |", "|---|---|---|---|---|---|---|"]
    for metric in dict.fromkeys(r["metric"] for r in rows):
        by = {r["impl"]: r for r in rows if r["metric"] == metric}
        first = by["on"]
        plain = speedups.BY_NAME[metric].plain if metric in speedups.BY_NAME else "every plain path"
        exact = {True: "yes", False: "no (float order)", "": ""}[first["exact"]]
        lines.append(f"| `{metric}` | {plain} | {first['workload']} | "
                     + " | ".join(cell_text(by.get(c)) for c in COLUMNS) + f" | {exact} |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--speedups-names", default="", help="switches to measure, comma-separated (default: all)")
    p.add_argument("--speedups-width", type=int, default=32, help="the nets' width (3xW; default 32)")
    p.add_argument("--speedups-group", type=int, default=5, help="seeds of the group (default 5)")
    p.add_argument("--speedups-rounds", type=int, default=4, help="rounds over the switches (default 4)")
    p.add_argument("--speedups-iters", type=int, default=3, help="timed iterations per window (default 3)")
    p.add_argument("--speedups-warmup", type=int, default=2, help="untimed iterations per window, >= 1 (default 2)")


def main(argv: list[str] | None = None) -> None:
    import torch

    p = argparse.ArgumentParser(prog="python -m benchmarks.speedups", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(markdown(bench_speedups(args, print)))


if __name__ == "__main__":
    main()
