"""Each seed's health during training: a seed whose actions, losses or parameters go non-finite is marked failed,
saying where, and the group goes on without it (its rows stop; its collected data is zeroed so that the others'
GAE and update see only finite numbers)."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase


class TrainingHealthError(FloatingPointError):
    """Non-finite losses, parameters or actions: the cell stops as failed, saying where."""


def finite_per_seed(tensors: list[torch.Tensor], k: int) -> list[bool]:
    """Per seed of a group (the leading K of each tensor's elements): are all its numbers finite?"""
    ok = torch.stack([torch.isfinite(t.detach().reshape(k, -1)).all(-1) for t in tensors]).all(0)
    return ok.tolist()


class Health:
    """Which of the group's K seeds are alive; `on_failed(i, message)` hears of each one that fails."""

    def __init__(self, k: int, on_failed: Callable[[int, str], None]):
        self.k, self.alive, self._on_failed = k, [True] * k, on_failed

    def fail(self, i: int, message: str) -> None:
        self.alive[i] = False
        self._on_failed(i, message)

    def check_actions(self, batch: TensorDictBase, where: str) -> TensorDictBase:
        """Fail the seeds whose collected actions are not finite; with any seed failed, the batch with its NaNs as
        zeros (GAE then keeps its output keys for everyone)."""
        for i, ok in enumerate(finite_per_seed([batch["action"]], self.k)):
            if self.alive[i] and not ok:
                self.fail(i, f"non-finite actions in the collected batch {where}")
        if all(self.alive):
            return batch
        return batch.apply(lambda x: x.nan_to_num() if x.is_floating_point() else x)

    def check_update(self, stats: dict[str, list[float]], params: list[torch.Tensor], where: str) -> None:
        """Fail the seeds whose update diagnostics (the first non-finite one, as computed) or parameters are not
        finite."""
        finite_params = finite_per_seed(params, self.k)
        for i in range(self.k):
            bad = [f"{name} = {v[i]}" for name, v in stats.items() if not math.isfinite(v[i])]
            if self.alive[i] and bad:
                self.fail(i, f"non-finite {bad[0]} in the PPO update {where}")
            elif self.alive[i] and not finite_params[i]:
                self.fail(i, f"non-finite parameters after the PPO update {where}")
