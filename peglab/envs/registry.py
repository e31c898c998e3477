"""The task registry (torch-free): `Task`, what a plant family gives peglab, and `TASKS`, by name.

A task is a package `peglab/envs/<name>/` whose `__init__` calls `register(Task(...))` (torch-free), with its
config schema (a dataclass, the `env` section: `TaskConfig`'s fields and its own), its YAML `conf/env/<name>.yaml`,
and its torch module `sim` (the physics as pure functions of tensors, the batched simulator the training env and
the evaluation rollout step, named as "module" and imported only when a cell runs). Everything else reads the
task through its entry: the networks' input and output sizes, the policy's observation keys, eval.csv's columns,
which algorithms it certifies. docs/architecture.md, "A new task", says which files a new one needs.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from omegaconf import MISSING

from peglab.schema.checks import fail


@dataclass
class TaskConfig:
    """The `env` section every task's schema extends; what the rest of peglab reads of any task's config (the
    fields of `COMMON_FIELDS`, which each task's dataclass declares in its own order)."""

    name: str = MISSING


# what peglab outside a task reads of its config: the step, the horizons, the parallel training envs
COMMON_FIELDS = ("name", "dt", "train_horizon", "test_horizon", "num_envs")


@dataclass(frozen=True)
class Task:
    name: str  # conf/env/<name>.yaml and env.name
    config: type  # the `env` section's dataclass (a TaskConfig with COMMON_FIELDS and the task's own)
    # its batched simulator, "module:Class" (torch, imported on first use): `Class(cfg, n, seed=, distribution=,
    # device=, trajectories=)` with `.state` (`.error`, `.error_integral` [N, channels]), `.traj`, `.plant`,
    # `reset(mask)`, `step(u)`, `block_state(k)`, `from_blocks(blocks)`, and the pure static functions
    # `advance(state, traj, u, plant)`, `sample(cfg, n, generator, distribution, device)`, `outputs(state)`
    sim: str
    channels: tuple[str, ...]  # the tracked error's channels, e.g. ("x", "f"): eval.csv's final_e_<channel>
    meanings: tuple[str, ...]  # what each channel is, for reports ("position", "force")
    outputs: tuple[str, ...]  # the plant's positions where a trajectory ends: eval.csv's final_<output>
    actions: int  # the command's size
    params: tuple[str, ...]  # a trajectory's plant parameters mu (eval.csv columns)
    goals: tuple[str, ...]  # its goal (eval.csv columns)
    inits: tuple[str, ...]  # its initial state (eval.csv columns)
    validate: Callable[[Any], None]  # its own rules on its env section: None or a ValueError naming the key
    # per channel, a fifth of the error that matters: the failure classes' oscillation amplitude and drift across
    # the tail (peglab.evaluation.failures.FailureThresholds)
    tail_scales: tuple[float, ...]
    error_key: str  # the observation of the tracking error e_k
    integral_key: str  # the observation of its integral sigma_k
    # the classical PI baseline's gains (algo=pi), {"kp": ..., "ki": ..., "bias": ...}, one value per channel each:
    # conf/algo/pi.yaml reads them
    pi_gains: dict[str, tuple[float, ...]]
    # its own audit metrics at states near the goal, "module:function" (torch), beside the equilibria every task's
    # audit computes (peglab.stability.audit): the peg's frozen Jacobians, Jury conditions and certified set
    local_audit: str | None = None
    # the config sections of the certified algorithms whose set is derived for this plant (C-PPO's `constraint`):
    # an algorithm with a certified set runs on a task only if it lists that algorithm's section
    certifies: tuple[str, ...] = ()

    def observation_keys(self, integral_input: bool) -> list[str]:
        """What a policy (and its critic) reads: [e], or [e, sigma] with the integral input."""
        return [self.error_key, self.integral_key] if integral_input else [self.error_key]

    def inputs(self, integral_input: bool) -> int:
        """The networks' input size: one value per channel of each observation read."""
        return len(self.channels) * (2 if integral_input else 1)

    def audit_near_goal(self) -> Callable[..., dict]:
        """Its `local_audit` function, imported on first use."""
        module, func = self.local_audit.split(":")
        return getattr(importlib.import_module(module), func)

    def columns(self) -> tuple[str, ...]:
        """The trajectory's draws that eval.csv records: parameters, goal, initial state."""
        return (*self.params, *self.goals, *self.inits)

    def simulator(self) -> type:
        """Its simulator class (`sim`), imported on first use."""
        module, cls = self.sim.split(":")
        return getattr(importlib.import_module(module), cls)


TASKS: dict[str, Task] = {}


def register(task: Task) -> Task:
    """Add `task` to the registry (its config must declare COMMON_FIELDS); returns it."""
    if task.name in TASKS:
        raise ValueError(f"task {task.name!r} is registered twice")
    declared = {f.name for f in fields(task.config)}
    missing = [f for f in COMMON_FIELDS if f not in declared]
    if not issubclass(task.config, TaskConfig) or missing:
        raise ValueError(f"task {task.name!r}: its config {task.config.__name__} must extend TaskConfig and declare "
                         f"{', '.join(COMMON_FIELDS)} (missing: {', '.join(missing) or 'none'})")
    TASKS[task.name] = task
    return task


def unregister(name: str) -> None:
    """Remove `name` (a test's toy task)."""
    TASKS.pop(name, None)


def task(name: str) -> Task:
    """The registry entry of `name` (a ValueError naming the allowed values otherwise)."""
    try:
        return TASKS[str(name)]
    except KeyError:
        fail("env.name", str(name), "allowed values are " + ", ".join(TASKS))
        raise  # unreachable: fail raises
