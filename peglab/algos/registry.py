"""The algorithm registry (torch-free): `Algorithm`, the interface every algorithm fills in, `REGISTRY` by name,
and `LEARNERS`, the ways an algorithm's networks are trained (PPO's today), by name.

An algorithm is a torch-free module `peglab/algos/<family>.py` that calls `register(Algorithm(...))` for each of
its names (`conf/algo/<name>.yaml`), holding its config section (a dataclass the schema adds as `algo.<section>`),
its `validate`, its learner (`learner=`: a `LEARNERS` name, or None for a policy evaluated as built) and, where it
has one, its certified set; its networks live in a torch module named by `mean` ("module:function", imported only
when a policy is built, so that the schema and the aggregator stay torch-free). A mean module may carry, as class
attributes, its group form (`stacked`: a `peglab.learning.replicas.Stacked` subclass built from K solo means; absent:
vmap of the solo module) and `knobs()` (extra controller readings for `peglab knobs`).

A learner (`register_learner(Learner(...))`) brings its settings, a dataclass whose fields are flat keys of the
`algo` section (`algo.lr`, `algo.clip_epsilon`, ...: the schema holds each, null for an algorithm whose learner does
not read it, and refuses it set there), their checks, and its update ("module:function", torch, imported only when
a cell trains). Everything else derives from the two registries: the `algo.name` values `validation` accepts, which
cells train and how, the audit's reference set, the cost model of `make reproduce-paper` and the arms of the report.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


def load(target: str | Callable[..., Any]) -> Callable[..., Any]:
    """A "module:function" target imported (or the function itself)."""
    if isinstance(target, str):
        module, func = target.split(":")
        return getattr(importlib.import_module(module), func)
    return target


@dataclass(frozen=True)
class Learner:
    """How an algorithm's networks are trained: its settings, their checks and its update.

    `update` builds, for a replicate group about to train (`peglab.jobs.train.start_group`), the object that
    trains it: `update(cfg, group, device, compiled)` returns one with `optim` (a torch optimiser over the group's
    stacked parameters, checkpointed per seed) and `__call__(batch, generators) -> {statistic: [one value per
    seed]}`, called with each collected batch ([K x num_envs, time]) and each seed's generator. Its settings hold
    `frames_per_batch` (the frames a seed collects per update: the collector and the rounds checks read it)."""

    name: str
    settings: type  # a dataclass: its fields are algo.<field> keys, null for algorithms of other learners
    update: str | Callable[..., Any]  # "module:function" (or the function): (cfg, group, device, compiled) -> update
    validate: Callable[[Any, Any], None] | None = None  # (settings, env) -> None or a ValueError naming the key

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.settings))

    def settings_of(self, algo: Any) -> Any:
        """Its settings as read from an `algo` section (a typed `self.settings` instance)."""
        return self.settings(**{key: getattr(algo, key) for key in self.keys})

    def build_update(self, cfg: Any, group: Any, device: Any, compiled: bool) -> Any:
        return load(self.update)(cfg, group, device, compiled)


@dataclass(frozen=True)
class Algorithm:
    name: str  # its conf/algo/<name>.yaml and algo.name
    summary: str  # one line for help texts and the README
    mean: str | Callable[[Any], Any]  # "module:function" (or the function) building the actor's mean from a RunConfig
    learner: str | None = "ppo"  # the LEARNERS entry that trains it; None: evaluated as built (the PI baseline)
    needs_integral: bool = False  # reads [e, sigma]: algo.integral_input must be true
    section: str | None = None  # the config section it needs, `algo.<section>` (one of `SECTIONS`)
    validate: Callable[[Any, Any], None] | None = None  # (algo, env) -> None or a ValueError naming the key
    # (env, its section or None) -> its certified set; None: it certifies nothing (the audit checks its policy
    # against the reference set: `audit_reference`)
    certified: Callable[[Any, Any], Any] | None = None
    cost_factor: float = 1.0  # its training cost per episode over an MLP policy's (peglab.cli.reproduce's model)
    # the actor mean's matmul layers, (inputs, outputs) per network, for (width, depth): the cost model's FLOPs of
    # a wide cell (peglab.cli.reproduce); None: one MLP from the policy's inputs to the two commands
    actor_nets: Callable[[int, int], list[list[tuple[int, int]]]] | None = None

    @property
    def trained(self) -> bool:
        """Whether a cell trains it (it has a learner) or evaluates it as built, once, at mark 0."""
        return self.learner is not None

    def build_mean(self, cfg: Any) -> Any:
        return load(self.mean)(cfg)

    def certified_set(self, env: Any, algo: Any = None) -> Any:
        """The set its policies are audited against: its own (from its section of `algo`, an `algo` config),
        or, where it certifies nothing, the reference algorithm's default set (`audit_reference`)."""
        if self.certified is not None:
            return self.certified(env, getattr(algo, self.section, None) if self.section else None)
        return audit_reference().certified(env, None)


REGISTRY: dict[str, Algorithm] = {}
SECTIONS: dict[str, type] = {}  # algo.<section> -> its dataclass; the schema's AlgoConfig has one field per entry
LEARNERS: dict[str, Learner] = {}  # by name; the schema's AlgoConfig has one (nullable) field per settings field


def register_learner(learner: Learner) -> Learner:
    """Add a learner; a settings key another learner also has must have the same type there (they share it)."""
    if learner.name in LEARNERS:
        raise ValueError(f"learner {learner.name!r} is registered twice")
    if "frames_per_batch" not in learner.keys:
        raise ValueError(f"learner {learner.name!r}: its settings must hold frames_per_batch (the collector's batch)")
    for key in learner.keys:
        if key in ("name", "integral_input", *SECTIONS):
            raise ValueError(f"learner {learner.name!r}: algo.{key} is already a key of every algo section")
    LEARNERS[learner.name] = learner
    return learner


def learner_of(algo: Algorithm | str) -> Learner | None:
    """The learner that trains `algo` (None: evaluated as built)."""
    entry = spec(algo) if isinstance(algo, str) else algo
    return None if entry.learner is None else LEARNERS[entry.learner]


def unread_keys(name: str) -> tuple[str, ...]:
    """The learner settings keys of the `algo` section that algorithm `name` does not read (every learner's keys
    that its own learner has not): null in its config, left out of its config.yaml, refused if set."""
    learner = learner_of(name)
    own = set(learner.keys) if learner else set()
    return tuple(dict.fromkeys(k for lr in LEARNERS.values() for k in lr.keys if k not in own))


def without_unread(config: dict[str, Any]) -> dict[str, Any]:
    """A plain config (a cell's config.yaml) without the `algo` keys its algorithm does not read: how a cell
    written when every algo section held PPO's settings (the PI baseline's did) reads now. Unchanged where the
    algorithm is not registered."""
    algo = config.get("algo")
    if not isinstance(algo, dict) or str(algo.get("name")) not in REGISTRY:
        return config
    drop = set(unread_keys(str(algo["name"])))
    return {**config, "algo": {k: v for k, v in algo.items() if k not in drop}}


def register(algo: Algorithm, section: type | None = None) -> Algorithm:
    """Add `algo` (and the dataclass of its config section, if it brings one) to the registry; returns it."""
    if algo.name in REGISTRY:
        raise ValueError(f"algorithm {algo.name!r} is registered twice")
    if algo.learner is not None and algo.learner not in LEARNERS:
        raise ValueError(f"algorithm {algo.name!r}: learner {algo.learner!r} is not registered (known: "
                         + ", ".join(LEARNERS) + "; None: evaluated as built)")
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


def audit_reference() -> Algorithm:
    """The algorithm whose default certified set the audit checks an uncertified policy against: the first
    registered one that certifies (C-PPO's `cppo`: the built-in families register first)."""
    for entry in REGISTRY.values():
        if entry.certified is not None:
            return entry
    raise ValueError("no registered algorithm certifies a set: the stability audit has no reference set")


def spec(name: str) -> Algorithm:
    """The registry entry of `name` (a ValueError naming the allowed values otherwise)."""
    try:
        return REGISTRY[str(name)]
    except KeyError:
        raise ValueError(f"config key 'algo.name' = {str(name)!r} is invalid: allowed values are "
                         + ", ".join(REGISTRY)) from None
