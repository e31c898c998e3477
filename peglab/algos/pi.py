"""The classical PI controller (conf/algo/pi.yaml), torch-free: its gains `algo.pi` and their checks. Not trained
(no learner, so no learner settings in its `algo` section): it goes through the same evaluation, audit and files as
the trained policies, at mark 0 (`peglab.algos.pi_mean`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING

from peglab.algos.registry import Algorithm, register
from peglab.envs import task
from peglab.schema.checks import fail

SECTION = "pi"


@dataclass
class PIGains:
    """The classical PI controller u_c = bias_c + kp_c e_c + ki_c sigma_c, one channel c per channel of the task."""

    kp: list[float] = MISSING
    ki: list[float] = MISSING
    bias: list[float] = MISSING


def validate(algo: Any, env: Any) -> None:
    channels = task(env.name).channels
    for key in ("kp", "ki", "bias"):
        if len(getattr(algo.pi, key)) != len(channels):
            fail(f"algo.pi.{key}", getattr(algo.pi, key),
                 f"must give one value per channel of env={env.name} ({', '.join(channels)})")


PI = register(Algorithm("pi", "the classical PI controller, not trained", mean="peglab.algos.pi_mean:build",
                        learner=None, needs_integral=True, section=SECTION, validate=validate), PIGains)
