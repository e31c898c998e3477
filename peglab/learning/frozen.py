"""A scope in which no parameter changes (`frozen_weights`): a rollout's steps, one batch of the collector's. Inside
it a module may keep what it derives from its weights between calls (C-PPO's monotone nets their softplus'd
weights: peglab.algos.cppo_mean.WeightCache); each new scope derives them afresh. Parameters are never checked
for changes (Adam's fused step updates them without bumping their version counters): the scope is the promise,
so only code that changes no weight inside it enters one. A leaf (torch only)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator

_STATE = {"depth": 0, "scope": 0}  # nesting depth; the id of the outermost scope entered last


@contextlib.contextmanager
def frozen_weights() -> Iterator[None]:
    """Within: the caller changes no parameter (nested scopes are one)."""
    if _STATE["depth"] == 0:
        _STATE["scope"] += 1
    _STATE["depth"] += 1
    try:
        yield
    finally:
        _STATE["depth"] -= 1


def current_scope() -> int | None:
    """The id of the scope in force (None outside any)."""
    return _STATE["scope"] if _STATE["depth"] else None


def frozen_batches(batches: Iterable) -> Iterator:
    """Each item of `batches` (a collector) drawn inside its own scope: the weights are fixed while a batch is
    collected and may change (the update) between batches."""
    it = iter(batches)
    while True:
        with frozen_weights():
            try:
                batch = next(it)
            except StopIteration:
                return
        yield batch
