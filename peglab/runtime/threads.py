"""How many torch threads a cell uses: `threads=auto` (the default) or a fixed count.

A second thread pays only where the work is large enough to split (the numbers: docs/performance.md, "Measurements
behind design choices in the code"). So `auto` gives a cell its share of the usable cores (all of them for a lone
cell, one each when as many cells as cores run side by side), and uses the share for training only from width 128
on, where the PPO update's matrices are big enough to split; so does the audit (its 20000 draws' Jacobians), and
the evaluation rollout from `ROLLOUT_SPLIT_MIN` test trajectories on. Below those a step is a few small ops: two
threads gained little or nothing on idle cores and, with the other core busy (a sweep beside it), a second thread
only waits, which made `peglab evaluate` of a few trajectories and the 3x32 audit several times slower
(benchmarks/eval_compile.py).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

AUTO = "auto"
WIDE = 128  # from this actor/critic width on, training gains from more than one thread (docs/performance.md)
ROLLOUT_SPLIT_MIN = 1000  # from this many test trajectories on, the evaluation rollout gains from more threads
ALLOWED = "auto, or a thread count >= 0 (0 keeps torch's default)"


@dataclass(frozen=True)
class CellThreads:
    """Torch threads for the two phases of a cell; 0 leaves torch's setting as it is."""

    train: int
    evaluate: int  # the audit's (and a rollout's where `rollout` is None)
    rollout: int | None = None  # the evaluation rollout's

    @property
    def rollouts(self) -> int:
        """The threads an evaluation rollout runs with: `rollout`, or `evaluate` where no rule set it."""
        return self.evaluate if self.rollout is None else self.rollout


def usable_cores() -> int:
    """Cores this process may run on: its CPU affinity (`taskset`, a cgroup cpuset), at most a SLURM job's
    `SLURM_CPUS_PER_TASK`; all cores where neither is known."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cores = os.cpu_count() or 1
    slurm = os.environ.get("SLURM_CPUS_PER_TASK", "")
    if slurm.isdigit() and int(slurm) > 0:
        cores = min(cores, int(slurm))
    return max(1, cores)


def parse(threads: str | int) -> str | int:
    """`auto`, or a non-negative thread count (0: torch's default); ValueError otherwise."""
    text = str(threads).strip().lower()
    if text == AUTO:
        return AUTO
    if not text.isdigit():
        raise ValueError(f"config key 'threads' = {threads!r} is invalid: {ALLOWED}")
    return int(text)


def cell_threads(threads: str | int, *, width: int, parallel_cells: int = 1, cores: int | None = None,
                 eval_trajectories: int | None = None) -> CellThreads:
    """The threads of one cell of width `width` among `parallel_cells` cells running at once on `cores` cores,
    its evaluation rollouts of `eval_trajectories` test trajectories (None: not known, as the audit's)."""
    value = parse(threads)
    if value != AUTO:
        return CellThreads(train=value, evaluate=value)
    share = max(1, (cores or usable_cores()) // max(1, parallel_cells))
    rollout = None if eval_trajectories is None else share if eval_trajectories >= ROLLOUT_SPLIT_MIN else 1
    wide = share if width >= WIDE else 1
    return CellThreads(train=wide, evaluate=wide, rollout=rollout)


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with `n` torch threads (0: unchanged) and restore the previous count after it."""
    import torch  # here: `parse` (config validation) stays torch-free

    before = torch.get_num_threads()
    if n > 0 and n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
