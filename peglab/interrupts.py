"""Graceful stops: SIGINT and SIGTERM ask a running cell to stop after a final checkpoint."""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any


class CellInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM: the cell wrote a checkpoint at the end of the current iteration and stopped."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


class StopRequests:
    """While active, SIGINT and SIGTERM only ask the cell to stop at the end of the current iteration (after a
    final checkpoint); a second signal stops at once. Outside the main thread signals are left alone."""

    def __init__(self):
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}: stopping without a checkpoint")
        self.signum = signum
        print(f"[peglab] {signal.Signals(signum).name}: stopping after this iteration (again to stop now)",
              file=sys.stderr, flush=True)

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
