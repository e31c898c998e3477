"""What an evaluation costs, before it runs (torch-free; `peglab evaluate` prints it, `peglab reproduce` sums it).

A rollout step of N test trajectories costs a fixed part (the step's few dozen small ops, whatever N) and a part
per trajectory (the policy's MLP and the physics); compiled, both shrink. The audit costs its draws' Jacobians.
Where each number was measured (one torch thread, 2 cores): docs/architecture.md, "Cost model", docs/performance.md
and benchmarks/eval_compile.py.
"""

from __future__ import annotations

import math

# seconds of one core per million trajectory-steps of a lone eager rollout (the part per trajectory), by width
EVAL_SECONDS_PER_MILLION_STEPS = {16: 0.6, 32: 0.7, 64: 0.9, 128: 2.0, 256: 5.0, 512: 16.0}
EVAL_COMPILE_GAIN = 1.69  # a compiled 3x32 rollout's speed over the eager one's (the part per trajectory)
STEP_SECONDS = {False: 0.24e-3, True: 0.13e-3}  # the fixed part of a step, eager and compiled (3x32, 8-64 trajectories)
COMPILE_SECONDS = 8.0  # compiling the rollout's step once per process (the measured range's top; a cold cache: more)
AUDIT_SECONDS_PER_DRAW = 25e-6  # the audit of a 3x32 policy, per draw (docs/performance.md); wider nets as the rollout


def _per_million(width: int) -> float:
    known = sorted(EVAL_SECONDS_PER_MILLION_STEPS)
    return EVAL_SECONDS_PER_MILLION_STEPS[min(known, key=lambda w: (abs(math.log(w / max(width, 1))), w))]


def rollout_seconds(width: int, trajectories: int, horizon: int, compiled: bool) -> float:
    """One core's seconds for a rollout of `trajectories` x `horizon` steps of a policy `width` units wide."""
    per_step = trajectories * _per_million(width) / 1e6 / (EVAL_COMPILE_GAIN if compiled else 1.0)
    return horizon * (STEP_SECONDS[compiled] + per_step) + (COMPILE_SECONDS if compiled else 0.0)


def audit_seconds(width: int, samples: int) -> float:
    return samples * AUDIT_SECONDS_PER_DRAW * _per_million(width) / EVAL_SECONDS_PER_MILLION_STEPS[32]


def evaluation_seconds(width: int, trajectories: int, horizon: int, samples: int, compiled: bool) -> float:
    """An evaluation's expected seconds: its rollout and its audit."""
    return rollout_seconds(width, trajectories, horizon, compiled) + audit_seconds(width, samples)
