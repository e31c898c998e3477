"""Shared helpers: small configs composed exactly as the command line composes them."""

from __future__ import annotations

import copy
import functools
import os

import pytest
import torch

from peglab.cli import compose
from peglab.runtime import interrupts

# A cell small enough for unit tests: 256-step episodes, 4 batches of 2048 frames, a short evaluation.
TINY = ["env.train_horizon=256", "env.test_horizon=512", "scale.episodes=32", "scale.checkpoint_marks=[16,32]",
        "scale.eval_marks=[16,32]", "scale.eval_trajectories=32", "progress=none", "threads=1",
        "audit.samples=2000"]


if os.environ.get("PYTEST_XDIST_WORKER"):  # `make test` runs a worker per core: one torch thread each
    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _restore_torch_state():
    """Cells set threads and seeds; keep tests independent of each other."""
    threads, rng = torch.get_num_threads(), torch.get_rng_state()
    yield
    torch.set_num_threads(threads)
    torch.set_rng_state(rng)


@pytest.fixture(autouse=True)
def _forget_stops():
    """A test that signals itself leaves no remembered stop behind (peglab.runtime.interrupts)."""
    yield
    interrupts._FIRST, interrupts._REMEMBER = None, False


@pytest.fixture
def tiny_cfg():
    def make(*overrides: str):
        return compose([*TINY, *overrides])
    return make


@functools.cache
def _defaults():
    return compose([])


def defaults(section: str):
    """A fresh copy of one section of the composed default config (the schema holds no values: conf/ does)."""
    return copy.deepcopy(getattr(_defaults(), section))
