"""What training costs before it runs (torch-free): the cost model `peglab reproduce` prints before a sweep starts
and the report quotes for an arm a scale does not train. Seconds of one core per training episode, by width, from
measured per-episode costs below 128 units and from the update's FLOPs at a measured rate above; an arm's
CPU-hours add its evaluations at the marks (peglab.evaluation.costs). Where each input was measured:
docs/architecture.md, "Cost model".
"""

from __future__ import annotations

import yaml

from peglab.algos import spec
from peglab.evaluation.costs import EVAL_COMPILE_GAIN, EVAL_SECONDS_PER_MILLION_STEPS
from peglab.locations import CONF_DIR
from peglab.runtime.compiling import AUTO_MIN_EPISODES
from peglab.schema import budget
from peglab.schema.presets import WIDE_SPLIT_MIN_WIDTH, Arm

# The cost model's measured inputs (where and when each was measured: docs/architecture.md, "Cost model"):
# seconds of one core per training episode (4000 frames and their PPO updates) of a lone eager ppo_tc cell, by
# width; an algorithm's `cost_factor` (peglab.algos) scales it (C-PPO's monotone nets: 1.5).
SECONDS_PER_EPISODE = {16: 0.43, 32: 0.45, 64: 0.53, 128: 0.74, 256: 1.3, 512: 4.2}
# A replicate group of 5's env-steps/s over a lone cell's, by width (`make bench`); 16 and 64 take 32's figure,
# 128 256's; a group of K < 5 gains at most K.
GROUP_GAIN = {32: 3.6, 256: 1.5, 512: 1.0}
GAIN_OF_WIDTH = {16: 32, 32: 32, 64: 32, 128: 256, 256: 256, 512: 512}
# compile=auto compiles runs of >= compiling.AUTO_MIN_EPISODES episodes (quick, paper): a compiled group of 5's
# throughput over the eager group's, by width (the evaluation's costs: peglab.evaluation.costs).
COMPILE_GAIN = {32: 1.45, 256: 1.10, 512: 1.12}


def group_gain(width: int, seeds: int) -> float:
    """How much faster than `seeds` lone cells a group of them trains (>= 1)."""
    return max(1.0, min(float(seeds), GROUP_GAIN[GAIN_OF_WIDTH[width]]))


# From this width on the update is matmul-bound and costs its FLOPs (a cell of any width has them counted by
# `update_flops`, checked against torch's FlopCounterMode in `make bench`): seconds = FLOPs / UPDATE_GFLOPS, the
# compiled wide update's achieved rate here, one thread, the other core busy, and the rest of an iteration
# (collection, GAE, rows) COLLECTION_SHARE of it (docs/performance.md, "The wide nets against the matmul limit").
FLOP_MODEL_MIN_WIDTH = 128
UPDATE_GFLOPS = 45.0
COLLECTION_SHARE = 0.1


def _env() -> dict:
    return yaml.safe_load((CONF_DIR / "env" / "peg.yaml").read_text())


def _algo_key(algo: str, key: str):
    """`key` of conf/algo/<algo>.yaml, or of the option its defaults list extends (cppo's ppo_tc)."""
    node = yaml.safe_load((CONF_DIR / "algo" / f"{algo}.yaml").read_text())
    if key in node:
        return node[key]
    parents = [d for d in node.get("defaults", []) if isinstance(d, str) and d != "_self_"]
    return _algo_key(parents[0], key) if parents else None


def update_flops(algo: str, actor: int, critic: int, depth: int = 3) -> float:
    """Matmul FLOPs of PPO's update per env-step: every epoch, each network's forward, its weight gradients and
    the input gradients of all its layers but the first (2 FLOPs a multiply-add)."""
    a = spec(algo)
    n_in = 4 if _algo_key(algo, "integral_input") else 2  # [e, sigma] or [e]
    nets = a.actor_nets(actor, depth) if a.actor_nets else [[(n_in, actor), *[(actor, actor)] * (depth - 1),
                                                               (actor, 2)]]
    nets += [[(n_in, critic), *[(critic, critic)] * (depth - 1), (critic, 1)]]
    macs = sum(3 * sum(i * o for i, o in net) - net[0][0] * net[0][1] for net in nets)
    return 2.0 * macs * int(_algo_key(algo, "num_epochs"))


def seconds_per_episode(algo: str, actor: int, critic: int, compiled: bool) -> float:
    """One seed's training episode on one core: the FLOP model for wide cells, the measured table below that."""
    width = max(actor, critic)
    if width >= FLOP_MODEL_MIN_WIDTH:
        secs = int(_env()["train_horizon"]) * update_flops(algo, actor, critic) / (UPDATE_GFLOPS * 1e9)
        secs /= 1 - COLLECTION_SHARE
        return secs if compiled else secs * COMPILE_GAIN[GAIN_OF_WIDTH[width]]
    secs = (SECONDS_PER_EPISODE[actor] + SECONDS_PER_EPISODE[critic]) / 2 * spec(algo).cost_factor
    return secs / COMPILE_GAIN[GAIN_OF_WIDTH[width]] if compiled else secs


def arm_hours(arm: Arm, sc: dict, seeds: int, grouped: bool) -> float:
    """CPU-hours of one trained arm at its budget `sc`: every seed's training (a replicate group's gain where
    `grouped`) and its evaluations at the marks."""
    width = max(arm.actor, arm.critic)
    compiled = sc["episodes"] >= AUTO_MIN_EPISODES  # what compile=auto does
    train = sc["episodes"] * seconds_per_episode(arm.algo, arm.actor, arm.critic, compiled)
    if grouped:
        train /= group_gain(width, seeds)
    evals = len(sc["eval_marks"]) * sc["eval_trajectories"] * 8000 / 1e6 * EVAL_SECONDS_PER_MILLION_STEPS[width]
    if compiled:
        evals /= EVAL_COMPILE_GAIN
    return seeds * (train + evals) / 3600


def queued_arm_hours(scale: dict, arm: Arm, seeds: int) -> float:
    """CPU-hours of `seeds` seeds of `arm` as `scale.arms` runs them: at the budget of the arm's width
    (`scale.wide`), a wide arm's seeds one process each, a narrow arm's as one replicate group."""
    width = max(arm.actor, arm.critic)
    return arm_hours(arm, budget.scale_for(scale, width), seeds, grouped=width < WIDE_SPLIT_MIN_WIDTH)
