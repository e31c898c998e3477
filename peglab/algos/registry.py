"""The algorithm registry (torch-free): `Algorithm`, the interface every algorithm fills in, and `REGISTRY`, by name.

An algorithm is a torch-free module `peglab/algos/<family>.py` that calls `register(Algorithm(...))` for each of
its names (`conf/algo/<name>.yaml`), holding its config section (a dataclass the schema adds as `algo.<section>`),
its `validate`, and, where it has one, its certified set; its networks live in a torch module named by `mean`
("module:function", imported only when a policy is built, so that the schema and the aggregator stay torch-free).
A mean module may carry, as class attributes, its group form (`stacked`: a `peglab.replicas.Stacked` subclass
built from K solo means; absent: vmap of the solo module) and `knobs()` (extra controller readings for
`peglab knobs`). Everything else derives from REGISTRY: the `algo.name` values `validation` accepts, which cells
train, the audit's reference set, the cost model of `make reproduce-paper` and the arms of the report.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Algorithm:
    name: str  # its conf/algo/<name>.yaml and algo.name
    summary: str  # one line for help texts and the README
    mean: str | Callable[[Any], Any]  # "module:function" (or the function) building the actor's mean from a RunConfig
    trained: bool = True  # PPO updates its networks; False: evaluated as built (the classical PI baseline)
    needs_integral: bool = False  # reads [e, sigma]: algo.integral_input must be true
    section: str | None = None  # the config section it needs, `algo.<section>` (one of `SECTIONS`)
    validate: Callable[[Any, Any], None] | None = None  # (algo, env) -> None or a ValueError naming the key
    certified: Callable[[Any, Any], Any] | None = None  # (env, section) -> its certified set (C-PPO's bounds)
    cost_factor: float = 1.0  # its training cost per episode over an MLP policy's (peglab.cli.reproduce's model)
    # the actor mean's matmul layers, (inputs, outputs) per network, for (width, depth): the cost model's FLOPs of
    # a wide cell (peglab.cli.reproduce); None: one MLP from the policy's inputs to the two commands
    actor_nets: Callable[[int, int], list[list[tuple[int, int]]]] | None = None

    @property
    def constrained(self) -> bool:
        """Its mean is certified stable by construction (C-PPO): absolute commands only, a stability set."""
        return self.certified is not None

    def build_mean(self, cfg: Any) -> Any:
        builder = self.mean
        if isinstance(builder, str):
            module, func = builder.split(":")
            builder = getattr(importlib.import_module(module), func)
        return builder(cfg)


REGISTRY: dict[str, Algorithm] = {}
SECTIONS: dict[str, type] = {}  # algo.<section> -> its dataclass; the schema's AlgoConfig has one field per entry


def register(algo: Algorithm, section: type | None = None) -> Algorithm:
    """Add `algo` (and the dataclass of its config section, if it brings one) to the registry; returns it."""
    if algo.name in REGISTRY:
        raise ValueError(f"algorithm {algo.name!r} is registered twice")
    if algo.section is not None:
        known = SECTIONS.get(algo.section)
        if section is None and known is None:
            raise ValueError(f"algorithm {algo.name!r} reads algo.{algo.section}: register its dataclass")
        if section is not None and known is not None and known is not section:
            raise ValueError(f"algo.{algo.section} is already {known.__name__}, not {section.__name__}")
        SECTIONS.setdefault(algo.section, section or known)
    REGISTRY[algo.name] = algo
    return algo


def unregister(name: str) -> None:
    """Remove `name` (a test's toy variant); its section stays if another algorithm reads it."""
    REGISTRY.pop(name, None)


def spec(name: str) -> Algorithm:
    """The registry entry of `name` (a ValueError naming the allowed values otherwise)."""
    try:
        return REGISTRY[str(name)]
    except KeyError:
        raise ValueError(f"config key 'algo.name' = {str(name)!r} is invalid: allowed values are "
                         + ", ".join(REGISTRY)) from None
