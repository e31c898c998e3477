"""The algorithms peglab knows, in one torch-free registry: `conf/algo/<name>.yaml` <-> `ALGOS[<name>]`.

Everything else derives from this table: the `algo.name` choices the schema accepts (`config.Algo`), the
cross-field rules `validation.validate` applies, which cells train (`trained`), which actor mean the policy builds
(`mean`, a `module:function` imported only when a policy is built, so this module and the config stay torch-free),
and what the aggregator and `make reproduce-paper` treat as C-PPO (`constrained`) or the untrained baseline.
Adding an algorithm is one entry here and one YAML file.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class AlgoSpec:
    name: str
    trained: bool  # PPO updates its networks; False: evaluated as built (the classical PI baseline)
    needs_integral: bool  # reads [e, sigma]: algo.integral_input must be true
    constrained: bool  # C-PPO's certified mean (design §6): needs algo.constraint, absolute commands only
    mean: str  # "module:function" building the actor's mean action from a RunConfig
    summary: str  # one line for help texts and the README

    def build_mean(self, cfg: Any) -> Any:
        module, func = self.mean.split(":")
        builder: Callable[[Any], Any] = getattr(importlib.import_module(module), func)
        return builder(cfg)


ALGOS: dict[str, AlgoSpec] = {spec.name: spec for spec in (
    AlgoSpec("ppo", True, False, False, "peglab.policy:mlp_mean", "PPO on the error e (no integral input)"),
    AlgoSpec("ppo_tc", True, False, False, "peglab.policy:mlp_mean",
             "PPO with the integral of the error (the soft terminal constraint), input [e, sigma]"),
    AlgoSpec("cppo", True, True, True, "peglab.policy:constrained_mean",
             "C-PPO: PPO on a mean whose slopes are certified stable for the training distribution"),
    AlgoSpec("cppo_robust", True, True, True, "peglab.policy:constrained_mean",
             "C-PPO certified for the shifted distribution too (algo.constraint.certify_for=shifted)"),
    AlgoSpec("pi", False, True, False, "peglab.policy:pi_mean", "the classical PI controller, not trained"),
)}


def spec(name: str) -> AlgoSpec:
    """The registry entry of `name` (a ValueError naming the allowed values otherwise)."""
    try:
        return ALGOS[str(name)]
    except KeyError:
        raise ValueError(f"config key 'algo.name' = {str(name)!r} is invalid: allowed values are "
                         + ", ".join(ALGOS)) from None

