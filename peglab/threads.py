"""How many torch threads a cell uses: `threads=auto` (the default) or a fixed count.

Measured on 2 idle cores (docs/performance.md; one lone cell, fresh processes, 2 threads against 1): training
~1.0x at 3x32, 1.0-1.06x at 3x64, ~1.07x at 3x128, ~1.36x at 3x256; the evaluation protocol's batched rollout
1.34x and the 20k-sample audit 1.24x at 3x32. So `auto` gives a cell its share of the usable cores (all of them
for a lone cell, one each when as many cells as cores run side by side), and uses the share for training only
from width 128 on, where the PPO update's matrices are big enough to split; evaluation and audit always use it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

AUTO = "auto"
WIDE = 128  # from this actor/critic width on, training gains from more than one thread (measured above)
ALLOWED = "auto, or a thread count >= 0 (0 keeps torch's default)"


@dataclass(frozen=True)
class CellThreads:
    """Torch threads for the two phases of a cell; 0 leaves torch's setting as it is."""

    train: int
    evaluate: int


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


def cell_threads(threads: str | int, *, width: int, parallel_cells: int = 1,
                 cores: int | None = None) -> CellThreads:
    """The threads of one cell of width `width` among `parallel_cells` cells running at once on `cores` cores."""
    value = parse(threads)
    if value != AUTO:
        return CellThreads(train=value, evaluate=value)
    share = max(1, (cores or usable_cores()) // max(1, parallel_cells))
    return CellThreads(train=share if width >= WIDE else 1, evaluate=share)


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
