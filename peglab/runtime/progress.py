"""Training progress: a tqdm bar on a terminal, log lines elsewhere (`progress=auto|bar|log|none`).

Without a bar a line comes about every LOG_EVERY_S seconds of training: episodes done, frames, throughput, the
latest mean return and an ETA (the training frames left at the measured throughput, plus the evaluation marks left
at what the last one cost). Those lines also fill the cell's peglab.log (with a bar, there only, the bar showing the
same numbers); the other log lines (the start line, the evaluation's announcements) are written above the bar.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from collections.abc import Iterator, Sequence

from tqdm import tqdm

from peglab.config import RunConfig
from peglab.runtime.logs import LOG

LOG_EVERY_S = 30.0  # seconds between plain log lines


def duration(seconds: float) -> str:
    """`42 s`, `4 min 50 s`, `2 h 05 min`."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def start_line(cfg: RunConfig, seeds: Sequence[int], device: str, initial: int = 0, compiled: bool = False) -> str:
    """What a training run is about to do, in one line (`initial`: the episodes a resumed run starts from)."""
    net = cfg.net
    width = f"{net.depth}x{net.actor}" + (f" (critic {net.depth}x{net.critic})" if net.critic != net.actor else "")
    seed_text = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {', '.join(map(str, seeds))} side by side"
    verb = f"resuming at episode {initial} of" if initial else "training"
    marks = ", ".join(map(str, cfg.scale.eval_marks))
    return (f"{verb} {cfg.algo.name} {width} {net.activation}, {seed_text}: {cfg.scale.episodes} episodes of "
            f"{cfg.env.train_horizon} steps on {cfg.env.num_envs} envs "
            f"({cfg.scale.episodes * cfg.env.train_horizon:,} frames per seed), device {device}"
            f"{', compiled' if compiled else ''}; evaluated at episodes {marks}")


class _AboveBar:
    """A console handler's stream while a bar shows: each record is written above the bar (tqdm.write)."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, s: str) -> None:
        tqdm.write(s, file=self.stream, end="")

    def flush(self) -> None:
        self.stream.flush()


class Progress:
    """`total` episodes, `initial` already done; `frames_per_episode` (the train horizon) turns episodes into the
    frames an ETA needs; `eval_marks`: the marks still to evaluate; `seeds`: how many train side by side (the
    frames are per seed, as in curve.csv)."""

    def __init__(self, mode: str, *, total: int, initial: int, frames_per_episode: int = 0,
                 eval_marks: Sequence[int] = (), seeds: int = 1):
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.mode, self.total, self.seeds = mode, total, seeds
        self.total_frames = total * frames_per_episode
        self.eval_marks = list(eval_marks)
        self.t_last = time.monotonic()
        self.t0: float | None = None  # training's clock starts at the first update (after the first batch)
        self.frames0 = 0
        self.paused = 0.0  # seconds spent evaluating since t0: not training throughput
        self.eval_cost: float | None = None  # seconds the last evaluation mark took
        self.last_return: float | None = None
        self.bar = None
        self._redirected: list[tuple[logging.StreamHandler, object]] = []
        if mode == "bar":
            self.bar = tqdm(total=total, initial=initial, unit="ep", dynamic_ncols=True,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} ep [{elapsed}{postfix}]")
            for h in logging.getLogger().handlers:
                if type(h) is logging.StreamHandler and h.stream in (sys.stderr, sys.stdout):
                    self._redirected.append((h, h.stream))
                    h.stream = _AboveBar(h.stream)

    @contextlib.contextmanager
    def evaluating(self) -> Iterator[None]:
        """Around an evaluation mark: its time is left out of the throughput and is the ETA's cost per mark."""
        start = time.monotonic()
        try:
            yield
        finally:
            self.eval_cost = time.monotonic() - start
            if self.t0 is not None:
                self.paused += self.eval_cost

    def rate(self, frames: int, now: float) -> float | None:
        """Training frames per second per seed since the first update, evaluations left out (None: no time yet)."""
        if self.t0 is None:
            return None
        elapsed = now - self.t0 - self.paused
        return (frames - self.frames0) / elapsed if elapsed > 0 else None

    def eta(self, episodes: int, frames: int, now: float) -> str:
        marks_left = sum(m > episodes for m in self.eval_marks)
        fps = self.rate(frames, now)
        if fps is None or fps <= 0 or not self.total_frames:
            return "n/a"
        seconds = max(self.total_frames - frames, 0) / fps
        if marks_left and self.eval_cost is None:
            return f"{duration(seconds)} + {marks_left} evaluation{'s' if marks_left > 1 else ''}"
        return duration(seconds + marks_left * (self.eval_cost or 0.0))

    def update(self, episodes: int, frames: int, returns: list[float]) -> None:
        now = time.monotonic()
        if self.t0 is None:
            self.frames0, self.t0 = frames, now
        if returns:
            self.last_return = sum(returns) / len(returns)
        fps = self.rate(frames, now)
        fps_text = ("n/a" if fps is None else f"{fps:,.0f}") + " frames/s"
        if self.seeds > 1:
            fps_text += f" (x {self.seeds} seeds)"
        ret = "n/a" if self.last_return is None else f"{self.last_return:.1f}"
        done = episodes >= self.total
        eta = self.eta(episodes, frames, now)
        if self.bar is not None:
            self.bar.n = episodes
            self.bar.set_postfix_str(f"{fps_text}, return {ret}" + ("" if done else f", ETA {eta}"))
        if self.mode in ("log", "bar") and (now - self.t_last >= LOG_EVERY_S or done):
            self.t_last = now  # with a bar on the terminal, the line goes to the cell's log file only
            tail = "" if done else f"  ETA {eta}"
            LOG.info(f"episodes {episodes}/{self.total}  frames {frames:,}  {fps_text}  return {ret}{tail}",
                     extra={"file_only": self.bar is not None})

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        for h, stream in self._redirected:
            h.stream = stream
        self._redirected.clear()
