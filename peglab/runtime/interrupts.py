"""Graceful stops: SIGINT and SIGTERM ask a running cell to stop after a final checkpoint.

A process remembers the first stop signal it received (`requested`): a sweep's worker that was asked to stop
starts no further cell, and the processes above it (a joblib multirun's parent, `peglab reproduce`) forward the
request to their children and wait for them instead of dying (`forwarding`), so that no cell is killed
while it writes its checkpoint. The same request can reach a cell twice (a terminal's Ctrl-C signals the whole
process group, and the parents forward it): a repeat within REPEAT_WINDOW_S counts once.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

REPEAT_WINDOW_S = 2.0  # a second signal sooner than this after the first is the same request, forwarded
_FIRST: tuple[int, float] | None = None  # (signal, time.monotonic()) of this process's first stop signal
_REMEMBER = False  # a sweep's process (record_stops, forwarding): a stop outlives the cell it stopped


def requested() -> int | None:
    """The first stop signal this process received (None: none)."""
    return _FIRST[0] if _FIRST else None


def _record(signum: int) -> bool:
    """Record a stop signal; True if it is a new request (not the first one arriving again)."""
    global _FIRST
    now = time.monotonic()
    if _FIRST is None:
        _FIRST = (signum, now)
        return True
    return now - _FIRST[1] >= REPEAT_WINDOW_S


def _unseen_by_dynamo(handler: Callable[[int, Any], None]) -> None:
    """Make torch.compile's frame hook leave `handler` (and what it calls) alone. Python runs a signal handler
    between two bytecodes of whatever frame is running; inside a compiled call (between the graphs around a graph
    break) that is the hook's, which then treats the handler as code to compile: under the trusted-guards stance
    (peglab.runtime.compiling.Trusted) that raised "Recompilation triggered" instead of running it, the call was
    retried as a data-dependent branch, and the stop request was lost (a cell went on training after SIGTERM).
    Nothing to do where torch is not loaded: nothing compiled runs there."""
    if "torch" not in sys.modules:
        return
    try:
        from torch._dynamo.eval_frame import set_code_exec_strategy
        from torch._dynamo.types import FrameAction, FrameExecStrategy
    except ImportError:  # a torch without the hook's per-code strategies
        return
    code = getattr(handler, "__func__", handler).__code__
    set_code_exec_strategy(code, FrameExecStrategy(FrameAction.SKIP, FrameAction.SKIP))


def _install(handler: Callable[[int, Any], None]) -> dict[int, Any]:
    """`handler` for SIGINT and SIGTERM; the handlers it replaced. Outside the main thread signals are left alone
    (Python only lets the main thread set them): nothing is replaced."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    _unseen_by_dynamo(handler)
    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


def record_stops() -> None:
    """Between cells (a sweep's worker): a stop signal is remembered, not fatal; the next cell will not start."""
    global _REMEMBER
    _REMEMBER = True

    def handler(signum, frame):
        _record(signum)

    _install(handler)


@contextlib.contextmanager
def forwarding(children: Callable[[], list[int]] | None = None):
    """While active, this process is a parent of cells (a joblib multirun, `peglab reproduce`): the first stop
    signal is passed on to the children as SIGTERM (each stops after its checkpoint) and the parent goes on waiting
    for them; a second one, later than REPEAT_WINDOW_S, stops the parent at once. Handlers and the remembered
    state are restored on exit (an in-process caller, e.g. a test, is left as it was)."""
    global _REMEMBER, _FIRST
    children = children or (lambda: [p.pid for p in multiprocessing.active_children()])

    def handler(signum, frame):
        first = _FIRST is None
        if not _record(signum):
            return
        if not first:
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}: stopping now")
        print(f"[peglab] {signal.Signals(signum).name}: asking the running cells to stop after their checkpoint "
              "(again to stop now)", file=sys.stderr, flush=True)
        for pid in children():
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    saved = (_REMEMBER, _FIRST)
    _REMEMBER = True
    old = _install(handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        _REMEMBER = saved[0]
        if not _REMEMBER:
            _FIRST = saved[1]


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
        new = _record(signum)
        if self.signum is not None:
            if not new:  # the same request, forwarded by a parent
                return
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}: stopping without a checkpoint")
        self.signum = signum
        print(f"[peglab] {signal.Signals(signum).name}: stopping after this iteration (again to stop now)",
              file=sys.stderr, flush=True)

    def __enter__(self) -> StopRequests:
        self._old = _install(self._handle)
        return self

    def __exit__(self, *exc) -> None:
        global _FIRST
        for sig, old in self._old.items():
            signal.signal(sig, old)
        if not _REMEMBER:  # a lone cell (a notebook's run_cell): the next one starts afresh
            _FIRST = None
