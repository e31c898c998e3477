"""Training progress: a tqdm bar on a terminal, log lines elsewhere (`progress=auto|bar|log|none`); the log lines
also fill the cell's peglab.log (with a bar, there only)."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

from peglab.logs import LOG

LOG_EVERY_S = 30.0  # seconds between plain log lines


class Progress:
    def __init__(self, mode: str, *, total: int, initial: int):
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.mode, self.total = mode, total
        self.t0 = self.t_last = time.monotonic()
        self.frames0: int | None = None
        self.last_return: float | None = None
        self.bar = tqdm(total=total, initial=initial, unit="ep", dynamic_ncols=True) if mode == "bar" else None

    def update(self, episodes: int, frames: int, returns: list[float]) -> None:
        if self.frames0 is None:
            self.frames0, self.t0 = frames, time.monotonic()
        if returns:
            self.last_return = sum(returns) / len(returns)
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        fps = (frames - self.frames0) / elapsed
        ret = "n/a" if self.last_return is None else f"{self.last_return:.1f}"
        if self.bar is not None:
            self.bar.n = episodes
            self.bar.set_postfix_str(f"{fps:,.0f} frames/s, return {ret}")
        if self.mode in ("log", "bar") and (time.monotonic() - self.t_last >= LOG_EVERY_S or episodes >= self.total):
            self.t_last = time.monotonic()  # with a bar on the terminal, the line goes to the cell's log file only
            LOG.info(f"episodes {episodes}/{self.total}  frames {frames:,}  {fps:,.0f} frames/s  return {ret}",
                     extra={"file_only": self.bar is not None})

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
