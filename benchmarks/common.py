"""What the benchmarks share (bench.py, phases.py, speedups.py): a composed config, a measurement's row, a training
window that stops itself (a group's, timed), and a row's table cell. A leaf: it imports no other benchmark module."""

from __future__ import annotations

import statistics


def compose_cfg(width: int, threads: int, *extra: str):
    """A config composed as the command line would, at 3x`width`, quiet (no progress, no logger)."""
    from peglab.cli import compose

    return compose([f"net={width}", f"threads={threads}", "progress=none", "logger=none", *extra])


def summary(values: list[float], stat: str = "median") -> dict:
    """A measurement's row: its median (or mean) with its range over the values."""
    center = statistics.median(values) if stat == "median" else statistics.fmean(values)
    return {"center": center, "stat": stat, "min": min(values), "max": max(values), "n": len(values),
            "values": values}


class WindowDone(Exception):
    """Raised by the window's callback to stop a peglab cell after its timed iterations."""


def window_cfg(width: int, threads: int, seed: int, warmup: int, iters: int, *extra: str):
    """A cell that never reaches an episode mark within its window: no evaluation, audit or checkpoint in it."""
    frames = (warmup + iters + 1) * 2048
    episodes = 16 * (frames // 4000 + 2)  # beyond the window at the default 16 envs x 4000-step episodes
    return compose_cfg(width, threads, f"seed={seed}", f"scale.episodes={episodes}", "scale.checkpoint_marks=[]",
                       "scale.eval_marks=[]", *extra)


def throughput(stamps: list[float], warmup: int, iters: int, frames_per_batch: int) -> float:
    """Env-steps/s of the `iters` iterations after `warmup`, from per-iteration time stamps."""
    return iters * frames_per_batch / (stamps[warmup + iters - 1] - stamps[warmup - 1])


def window_group(cfg, warmup: int, iters: int, size: int) -> float:
    """One window of a replicate group of `size` seeds (`run_group`, one process): env-steps/s summed over seeds."""
    import tempfile
    import time
    from pathlib import Path

    from peglab.config import solo
    from peglab.jobs import run_group
    from peglab.jobs.train import CellEvent

    stamps: list[float] = []

    def callback(event: CellEvent) -> None:
        stamps.append(time.perf_counter())
        if event.counters.iteration >= warmup + iters:
            raise WindowDone

    seeds = [cfg.seed + 1000 * k for k in range(size)]
    with tempfile.TemporaryDirectory(prefix="peglab-bench-") as tmp:
        try:
            run_group([solo(cfg, s) for s in seeds], [Path(tmp) / f"seed{s}" for s in seeds], callback=callback)
        except WindowDone:
            pass
    if len(stamps) < warmup + iters:
        raise RuntimeError(f"the peglab group ended after {len(stamps)} iterations, before its window")
    return size * throughput(stamps, warmup, iters, cfg.algo.frames_per_batch)


def _fmt(value: float, unit: str) -> str:
    if unit == "env-steps/s":
        return f"{value / 1000:.1f}k" if value >= 1000 else f"{value:.0f}"
    if unit == "ratio":
        return f"{value:.2f}"
    if unit == "difference":
        return f"{value:.3g}"
    if unit in ("MiB", "return"):
        return f"{value:.0f}" if abs(value) >= 100 else f"{value:.1f}"
    return f"{value:.3g}" if value < 100 else f"{value:.0f}"


def cell_text(row: dict | None) -> str:
    """A row as a table cell: its center, then (min–max) where it has more than one value."""
    if row is None:
        return ""
    if row["n"] == 1:
        return _fmt(row["center"], row["unit"])
    return f"{_fmt(row['center'], row['unit'])} ({_fmt(row['min'], row['unit'])}–{_fmt(row['max'], row['unit'])})"
