"""The tasks peglab knows, as a registry (BenchMARL's shape): `conf/env/<name>.yaml` <-> `TASKS[<name>]`.

    registry.py   `Task` (the interface), `TaskConfig` (the `env` section's base), `register`, `task`
    peg/          the paper's peg-touching task (its schema and checks torch-free; its physics in peg/sim.py)

Torch-free: the schema (`peglab.config`), its validation and the aggregator read it. Adding a task: a package here
whose `__init__` calls `register` (every subpackage is imported, the built-in ones first) and its YAML in conf/env
(docs/architecture.md, "A new task").
"""

from __future__ import annotations

import importlib
import pkgutil

from peglab.envs.registry import COMMON_FIELDS, TASKS, Task, TaskConfig, register, task, unregister

BUILT_IN = ("peg",)  # registered first, in this order
PACKAGES = [importlib.import_module(f"{__name__}.{name}") for name in BUILT_IN] + [
    importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)
    if m.ispkg and m.name not in BUILT_IN]

__all__ = ["COMMON_FIELDS", "PACKAGES", "TASKS", "Task", "TaskConfig", "register", "task", "unregister"]
