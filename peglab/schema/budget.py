"""A scale's budget for its widest cells (`scale.wide`), resolved once, when a config is composed.

A cell whose actor or critic is at least `scale.wide.min_width` wide runs the budget's episodes, marks, envs, test
trajectories and audit draws instead of the scale's, unless the command line set one of those keys itself (then
the scale's values with the ones given run, and the budget is not used). scale=tiny gives its 3x128 .. 3x512
cells 2 episodes on 2 envs, so that `make reproduce-paper SCALE=tiny` (the smoke test) runs every preset in
minutes: at tiny's 32 episodes those cells took 26 of its 37 minutes (docs/reproducing.md). The cell's config.yaml
records what it ran: a wide cell's own episodes, marks, env.num_envs and audit.samples beside `scale.wide`; any
other cell's config holds `scale.wide: null` (the budget changes nothing of it). The aggregator pools both
(`pool_scale`). Torch-free.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from peglab.config import RunConfig

# The scale keys a wide cell's budget sets: the aggregator compares the rest of its scale with the other cells'.
SCALE_KEYS = ("episodes", "checkpoint_marks", "eval_marks", "eval_trajectories", "generalization_episode", "wide")
KEYS = (*(f"scale.{k}" for k in SCALE_KEYS[:-1]), "env.num_envs", "audit.samples")  # every key it sets


def set_keys(config: dict, defaults: dict) -> list[str]:
    """The budget's keys (KEYS) whose value in a resolved `config` differs from `defaults` (the config of its group
    options alone): the ones the command line set."""
    def get(d: dict, key: str):
        for part in key.split("."):
            d = d.get(part) if isinstance(d, dict) else None
        return d
    return [k for k in KEYS if get(config, k) != get(defaults, k)]


def width(net: Any) -> int:
    """A net's width for the budget: its actor's or its critic's, whichever is wider."""
    get = net.get if isinstance(net, dict) else lambda k, d=None: getattr(net, k, d)
    return max(int(get("actor", 0) or 0), int(get("critic", 0) or 0))


def is_wide(cfg: RunConfig) -> bool:
    wide = cfg.scale.wide
    return wide is not None and width(cfg.net) >= wide.min_width


def apply(cfg: RunConfig, given: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """`cfg` as its cell runs it: a wide cell with the budget's values, any other (or one whose command line set
    one of KEYS, listed in `given`) without `scale.wide`. Idempotent (a cell's config.yaml, read back, resolves to
    itself)."""
    wide = cfg.scale.wide
    if wide is None:
        return cfg
    if not is_wide(cfg) or given:
        return dataclasses.replace(cfg, scale=dataclasses.replace(cfg.scale, wide=None))
    marks = list(wide.marks)
    scale = dataclasses.replace(cfg.scale, episodes=wide.episodes, checkpoint_marks=marks, eval_marks=list(marks),
                                eval_trajectories=wide.eval_trajectories,
                                generalization_episode=max(marks) if marks else cfg.scale.generalization_episode)
    return dataclasses.replace(cfg, scale=scale, env=dataclasses.replace(cfg.env, num_envs=wide.num_envs),
                               audit=dataclasses.replace(cfg.audit, samples=wide.audit_samples))


def describe(cfg: RunConfig) -> str | None:
    """The line a wide cell logs when it starts (None for any other)."""
    wide = cfg.scale.wide
    if wide is None or not is_wide(cfg):
        return None
    return (f"scale={cfg.scale.name}'s budget for nets from {wide.min_width} units wide (scale.wide): "
            f"{wide.episodes} episodes on {wide.num_envs} envs, marks {list(wide.marks)}, "
            f"{wide.eval_trajectories} test trajectories, {wide.audit_samples} audit draws; scale.wide=null runs "
            f"the scale's own")


def scale_for(scale: dict, net_width: int) -> dict:
    """A scale's section (a dict, as conf/scale/*.yaml holds it) as a cell of this width runs it (cost estimates)."""
    wide = scale.get("wide")
    if not wide or net_width < wide["min_width"]:
        return scale
    return {**scale, "episodes": wide["episodes"], "checkpoint_marks": list(wide["marks"]),
            "eval_marks": list(wide["marks"]), "eval_trajectories": wide["eval_trajectories"]}


def pool_scale(config: dict) -> tuple[str, dict]:
    """('wide' or 'full', the part of a cell's config.yaml scale section that cells of its kind in one pool share): a
    wide cell's scale with its budget in place of the keys that budget set, any other's whole."""
    scale = dict(config.get("scale") or {})
    scale.pop("arms", None)  # what `peglab reproduce` runs, not what a cell ran: cells need not share it
    wide = scale.pop("wide", None)  # none, or absent (cells written before the key): the same
    if wide and width(config.get("net") or {}) >= int(wide.get("min_width", 0)):
        return "wide", {**{k: v for k, v in scale.items() if k not in SCALE_KEYS}, "wide": wide}
    return "full", scale


def sentence(wide: dict | None) -> str:
    """What a report says of the budget its wide cells ran ('' for none)."""
    if not wide:
        return ""
    return (f" Cells from {wide.get('min_width')} units wide (actor or critic) ran the scale's budget for them "
            f"(`scale.wide`): {wide.get('episodes')} episodes on {wide.get('num_envs')} envs, evaluation at "
            f"{wide.get('marks')} on {wide.get('eval_trajectories')} trajectories, {wide.get('audit_samples')} audit "
            "draws.")
