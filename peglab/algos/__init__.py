"""The algorithms peglab knows, as a registry (BenchMARL's shape): `conf/algo/<name>.yaml` <-> `REGISTRY[<name>]`.

    registry.py   `Algorithm` (the interface), `register`, `spec`; `REGISTRY` by name, `SECTIONS` by config section;
                  `Learner`, `register_learner`; `LEARNERS` by name (how an algorithm is trained)
    ppo.py        the `ppo` learner (its settings, flat `algo.<key>`s, their checks, its update); `ppo`, `ppo_tc`
    cppo.py       C-PPO's section `algo.constraint`, its checks and certified set; `cppo`, `cppo_robust`, `cppo_lam`
    pi.py         the PI controller's gains `algo.pi`; `pi` (no learner: evaluated as built)
    *_mean.py     each one's actor mean (torch; imported only when a policy is built)

Torch-free: the schema (`peglab.config`), its validation and the aggregator read it. Adding an algorithm: a module
here that calls `register` (every module of this folder but the registry and the `*_mean` ones is imported, the
built-in families first) and its YAML in conf/algo (docs/architecture.md).
"""

from __future__ import annotations

import importlib
import pkgutil

from peglab.algos.registry import (
    LEARNERS,
    REGISTRY,
    SECTIONS,
    Algorithm,
    Learner,
    register,
    register_learner,
    spec,
    unregister,
)

BUILT_IN = ("ppo", "cppo", "pi")  # registered first, in this order (the order of REGISTRY, help and errors)
FAMILIES = [importlib.import_module(f"{__name__}.{name}") for name in BUILT_IN] + [
    importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)
    if m.name not in ("registry", *BUILT_IN) and not m.name.endswith("_mean")]
ALGOS = REGISTRY  # the name the rest of peglab reads

__all__ = ["ALGOS", "FAMILIES", "LEARNERS", "REGISTRY", "SECTIONS", "Algorithm", "Learner", "register",
           "register_learner", "spec", "unregister"]
