"""The building blocks of config checks (torch-free, a leaf): each failure is a ValueError naming the key, its
value and what is allowed; a warning names the key once per process."""

from __future__ import annotations

import dataclasses
import math
import warnings
from enum import Enum
from typing import Any


class ConfigWarning(UserWarning):
    """A config that runs but probably not as meant (each key warned about once per process)."""


WARNED: set[str] = set()


def plain(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, list):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value



def fail(key: str, value: Any, allowed: str) -> None:
    raise ValueError(f"config key '{key}' = {plain(value)!r} is invalid: {allowed}")


def warn(key: str, message: str) -> None:
    if key not in WARNED:
        WARNED.add(key)
        warnings.warn(f"config key '{key}': {message}", ConfigWarning, stacklevel=3)


def check_positive(key: str, value: float) -> None:
    if not value > 0:
        fail(key, value, "must be > 0")


def check_within(key: str, value: float, lo: float, hi: float, *, open_lo: bool = False,
                  open_hi: bool = False) -> None:
    if (value <= lo if open_lo else value < lo) or (value >= hi if open_hi else value > hi):
        fail(key, value, f"must lie in {'(' if open_lo else '['}{lo}, {hi}{')' if open_hi else ']'}")


def check_range(key: str, value: list[float]) -> None:
    if len(value) != 2:
        fail(key, value, "must be a [low, high] pair")
    if value[0] > value[1]:
        fail(key, value, f"low {value[0]} is above high {value[1]}")


def check_marks(key: str, marks: list[int], episodes: int, episodes_key: str = "scale.episodes") -> None:
    if list(marks) != sorted(set(marks)):
        fail(key, marks, "must be strictly increasing")
    for m in marks:
        if not 0 < m <= episodes:
            fail(key, marks, f"every mark must lie in (0, {episodes_key}={episodes}]")


def check_finite(node: Any, key: str = "") -> None:
    """Every float in a config (lists included) is finite: nan or inf would train or evaluate nonsense."""
    if dataclasses.is_dataclass(node):
        for f in dataclasses.fields(node):
            check_finite(getattr(node, f.name), f"{key}.{f.name}" if key else f.name)
        return
    if isinstance(node, float) and not math.isfinite(node):
        fail(key, node, "must be a finite number")
    if isinstance(node, list) and any(isinstance(v, float) and not math.isfinite(v) for v in node):
        fail(key, node, "every entry must be a finite number")
