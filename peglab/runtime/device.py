"""The torch device a cell runs on (`device=cpu|cuda|cuda:N`), checked against what this machine has."""

from __future__ import annotations

import torch


def resolve_device(device: str) -> torch.device:
    """The torch device named by `device`, or a ValueError naming the key and what is allowed here."""
    def fail(allowed: str) -> None:
        raise ValueError(f"config key 'device' = {device!r} is invalid: {allowed}")

    try:
        dev = torch.device(device)
    except RuntimeError:
        fail("allowed values are cpu, cuda or cuda:N")
    if dev.type not in ("cpu", "cuda"):
        fail("allowed values are cpu, cuda or cuda:N")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            fail("this machine has no CUDA device torch can use; use device=cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            fail(f"this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev
