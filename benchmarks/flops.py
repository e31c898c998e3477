"""The PPO update of the wide nets against this machine's matmul limit: `python -m benchmarks.flops [options]`
(and a section of `make bench`).

For each (algo, net) of `--arms`, one cell is built on peglab's real path (`peglab.jobs.train.start_group`: its
networks, loss, optimiser and collector), one batch is collected and GAE'd, and then `peglab.learning.ppo.ppo_update`
(every epoch and minibatch of one batch: what training spends per batch beside the collection) is timed `--reps` times
on that batch, compiled or eager as `--compile` says, after one untimed update (the compile, the warm-up). Beside
it, in the same process and rounds:

- the update's FLOPs per env-step, counted by `torch.utils.flop_counter.FlopCounterMode` over one eager minibatch
  forward + backward (every matmul of the loss, its backward included; the elementwise work is not counted) times
  the minibatches of an update, over the batch's frames;
- the achieved rate: those FLOPs over the update's time per env-step, GFLOP/s;
- the machine's sgemm rate, one thread: a loop of 512 x 512 by 512 x 512 float32 matmuls (`torch.mm`), GFLOP/s;
- their ratio, the share of the matmul limit the update reaches.

Rounds alternate the arms (`--rounds`), so drift falls on all of them alike; medians over rounds are reported.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.common import summary

DEFAULT_ARMS = "ppo_tc:256,ppo_tc:512,ppo_tc:512c32,cppo:256,cppo:512,cppo:512c32"


def sgemm_gflops(n: int = 512, seconds: float = 1.0) -> float:
    """One thread's float32 matmul rate on n-cubes, GFLOP/s (2 n^3 FLOPs a product)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    out = torch.empty(n, n)
    for _ in range(3):
        torch.mm(a, b, out=out)
    reps, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        for _ in range(10):
            torch.mm(a, b, out=out)
        reps += 10
    return 2 * n**3 * reps / elapsed / 1e9


class Arm:
    """One (algo, net) cell's update, built once, timed on one collected batch."""

    def __init__(self, algo: str, net: str, compile: bool, folder: Path):
        from peglab.cells.store import CellFiles
        from peglab.cli import compose
        from peglab.jobs.train import start_group
        from peglab.learning.ppo import minibatches_per_update

        self.label = f"{algo} {net_label(net)}"
        # scale=workstation: the scale these widths train at (tiny's wide budget would collect on 2 envs)
        self.cfg = compose([f"algo={algo}", f"net={net}", "scale=workstation", "threads=1", "progress=none",
                            "logger=none", f"compile={str(compile).lower()}"])
        files = [CellFiles(folder / f"{algo}-{net}")]
        self.run = start_group([self.cfg], files, torch.device("cpu"), compile)
        batch = next(iter(self.run.collector))
        with torch.no_grad():
            self.run.update.gae(batch)
        self.batch = batch.reshape(1, -1)
        self.frames = self.batch.numel()
        self.minibatches = minibatches_per_update(self.cfg)
        self.update()  # the compile (or eager warm-up), untimed

    def update(self) -> float:
        from peglab.learning.ppo import ppo_update

        t0 = time.perf_counter()
        ppo_update(self.batch, self.run.update, self.run.group.generators)
        return time.perf_counter() - t0

    def flops_per_env_step(self) -> float:
        """Matmul FLOPs of one update (forward + backward of every minibatch) per frame of the batch."""
        from torch.utils.flop_counter import FlopCounterMode

        from peglab.learning.ppo import forward_backward, loss_keys, settings

        loss = self.run.update.loss_module
        mb = self.batch.select(*loss_keys(loss))[:, :settings(self.cfg).minibatch_size]
        with FlopCounterMode(display=False) as counter:
            forward_backward(loss, self.run.params, self.cfg.algo.max_grad_norm, mb)
        self.run.update.optim.zero_grad(set_to_none=True)
        return counter.get_total_flops() * self.minibatches / self.frames

    def close(self) -> None:
        self.run.collector.shutdown()


def net_label(net: str) -> str:
    return f"3x{net[:-3]}/3x{net[-2:]}" if "c" in net else f"3x{net}"


def bench_flops(args, log) -> list[dict]:
    """The rows of the flops section: per arm its FLOPs, update throughput, achieved rate, its share of the
    sgemm rate of the same round, and against ppo_tc at the same net (time and FLOPs: C-PPO's actor is two
    monotone nets, one per channel, each of the net's width)."""
    torch.set_num_threads(1)
    arms_spec = [a.split(":") for a in args.flops_arms.split(",") if a]
    with tempfile.TemporaryDirectory(prefix="peglab-flops-") as tmp:
        arms = [Arm(algo, net, args.flops_compile, Path(tmp)) for algo, net in arms_spec]
        flops = {a.label: a.flops_per_env_step() for a in arms}
        times: dict[str, list[float]] = {a.label: [] for a in arms}
        sgemm: list[float] = []
        for r in range(args.flops_rounds):
            sgemm.append(sgemm_gflops())
            for a in arms:
                times[a.label].append(statistics.median(a.update() for _ in range(args.flops_reps)) / a.frames)
            log(f"  flops round {r + 1}/{args.flops_rounds}: sgemm {sgemm[-1]:.1f} GFLOP/s; "
                + ", ".join(f"{a.label} {flops[a.label] / times[a.label][-1] / 1e9:.1f}" for a in arms)
                + " GFLOP/s")
        nets = {a.label: a.label.split(" ", 1)[1] for a in arms}
        for a in arms:
            a.close()
    mode = "compiled" if args.flops_compile else "eager"
    rows = [dict(section="flops", metric="sgemm 512^3", unit="GFLOP/s", impl="torch.mm, one thread",
                 **summary(sgemm))]
    for label, ts in times.items():
        rates = [flops[label] / t / 1e9 for t in ts]
        base = f"ppo_tc {nets[label]}"
        rows += [dict(section="flops", metric=label, unit=unit, impl=what, **summary(v)) for what, unit, v in (
            ("FLOPs per env-step", "MFLOP", [flops[label] / 1e6]),
            ("update env-steps/s", "1/s", [1 / t for t in ts]),
            ("achieved", "GFLOP/s", rates),
            ("share of sgemm", "ratio", [rate / sg for rate, sg in zip(rates, sgemm, strict=True)]))]
        if base in times and base != label:  # per round: this arm's update time over ppo_tc's at the same net
            rows.append(dict(section="flops", metric=label, unit="ratio", impl="time vs ppo_tc",
                             **summary([t / b for t, b in zip(ts, times[base], strict=True)])))
            rows.append(dict(section="flops", metric=label, unit="ratio", impl="FLOPs vs ppo_tc",
                             **summary([flops[label] / flops[base]])))
    for r in rows:
        r["mode"] = mode
    return rows


COLUMNS = ("FLOPs per env-step", "update env-steps/s", "achieved", "share of sgemm", "time vs ppo_tc",
           "FLOPs vs ppo_tc")


def _cell(row: dict | None) -> str:
    if row is None:
        return ""
    fmt = "{:.2f}" if row["unit"] == "ratio" else "{:.3g}" if row["center"] < 100 else "{:.0f}"
    if row["n"] == 1 or row["min"] == row["max"]:
        return fmt.format(row["center"])
    return f"{fmt.format(row['center'])} ({fmt.format(row['min'])}–{fmt.format(row['max'])})"


def markdown(rows: list[dict]) -> str:
    """The flops section as its own table: one row per arm, the sgemm rate above it."""
    rows = [r for r in rows if r["section"] == "flops"]
    if not rows:
        return ""
    sg = next(r for r in rows if r["metric"] == "sgemm 512^3")
    lines = [f"sgemm rate (512^3 float32 `torch.mm`, one thread, once per round): {_cell(sg)} GFLOP/s. "
             f"The update: `ppo_update` on one collected batch ({rows[-1]['mode']}), FLOPs counted by "
             "`torch.utils.flop_counter.FlopCounterMode` (matmuls, forward and backward), median (min–max) over "
             "rounds.", "", "| arm | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for metric in dict.fromkeys(r["metric"] for r in rows if r is not sg):
        by = {r["impl"]: r for r in rows if r["metric"] == metric}
        lines.append(f"| {metric} | " + " | ".join(_cell(by.get(c)) for c in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--flops-arms", default=DEFAULT_ARMS, help=f"algo:net pairs ({DEFAULT_ARMS}; '' for none)")
    p.add_argument("--flops-rounds", type=int, default=3, help="rounds over the arms (3)")
    p.add_argument("--flops-reps", type=int, default=3, help="updates timed per arm and round (median; 3)")
    p.add_argument("--flops-compile", action=argparse.BooleanOptionalAction, default=True,
                   help="time the compiled update, as training at >= 500 episodes runs it (default on)")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.flops", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    print(markdown(bench_flops(args, print)))


if __name__ == "__main__":
    main()
