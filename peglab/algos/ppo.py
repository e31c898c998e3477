"""PPO (paper Table I; the rest as OpenAI baselines PPO2), torch-free: the `ppo` learner (its settings
`PPOSettings`, flat keys of the `algo` section of every algorithm it trains, their checks, and its update,
`peglab.learning.ppo.build_update`) and the two PPO variants: `ppo` reads the error e, `ppo_tc` also its integral sigma
(the soft terminal constraint). Their actor mean is an MLP (`peglab.algos.ppo_mean`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING

from peglab.algos.registry import Algorithm, Learner, register, register_learner
from peglab.schema.checks import check_positive, check_within, fail

# how a clipped value update is scored (with clip_value): the larger of the unclipped and the clipped prediction's
# losses (baselines PPO2, TorchRL), or the clipped prediction's alone (Stable-Baselines3)
VALUE_CLIP_RULES = ("max", "clipped")
INIT_LOG_STD_RANGE = (-10.0, 2.0)  # exp(2) = 7.4 already spans the widest clip box; below exp(-10) nothing explores


@dataclass
class PPOSettings:
    """PPO's settings, as `algo.<field>` (their values and comments: conf/algo/ppo.yaml)."""

    frames_per_batch: int = MISSING
    num_epochs: int = MISSING
    num_minibatches: int = MISSING
    lr: float = MISSING
    adam_eps: float = MISSING
    clip_epsilon: float = MISSING
    clip_value: bool = MISSING
    value_clip_rule: str = MISSING
    vf_coef: float = MISSING
    entropy_coeff: float = MISSING
    max_grad_norm: float = MISSING
    gamma: float = MISSING
    lmbda: float = MISSING
    normalize_advantage: bool = MISSING
    init_log_std: float = MISSING

    @property
    def minibatch_size(self) -> int:
        return self.frames_per_batch // self.num_minibatches

    @property
    def critic_coeff(self) -> float:
        """TorchRL's weight on its l2 value loss `(V - R)^2`: baselines' `vf_coef` weighs `0.5 (V - R)^2`."""
        return 0.5 * self.vf_coef


def validate_settings(algo: PPOSettings, env: Any) -> None:
    """The PPO settings' own rules and how they meet the env's batch."""
    for key in ("frames_per_batch", "num_epochs", "num_minibatches", "adam_eps", "max_grad_norm"):
        check_positive(f"algo.{key}", getattr(algo, key))
    check_within("algo.lr", algo.lr, 0, 1, open_lo=True)
    check_within("algo.clip_epsilon", algo.clip_epsilon, 0, 1, open_lo=True, open_hi=True)
    check_within("algo.init_log_std", algo.init_log_std, *INIT_LOG_STD_RANGE)
    if algo.value_clip_rule not in VALUE_CLIP_RULES:
        fail("algo.value_clip_rule", algo.value_clip_rule, f"must be one of {', '.join(VALUE_CLIP_RULES)}")
    for key in ("vf_coef", "entropy_coeff"):
        if getattr(algo, key) < 0:
            fail(f"algo.{key}", getattr(algo, key), "must be >= 0")
    for key in ("gamma", "lmbda"):
        check_within(f"algo.{key}", getattr(algo, key), 0, 1)
    if algo.frames_per_batch % env.num_envs:
        fail("algo.frames_per_batch", algo.frames_per_batch,
             f"must be a multiple of env.num_envs={env.num_envs} (each env runs the same number of steps)")
    if algo.frames_per_batch % algo.num_minibatches:
        fail("algo.num_minibatches", algo.num_minibatches,
             f"must divide algo.frames_per_batch={algo.frames_per_batch} into equal minibatches")


LEARNER = register_learner(Learner("ppo", PPOSettings, update="peglab.learning.ppo:build_update",
                                   validate=validate_settings))
PPO = register(Algorithm("ppo", "PPO on the error e (no integral input)", mean="peglab.algos.ppo_mean:build"))
PPO_TC = register(Algorithm("ppo_tc", "PPO with the integral of the error (the soft terminal constraint), input "
                            "[e, sigma]", mean="peglab.algos.ppo_mean:build"))
