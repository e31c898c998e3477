"""PPO's actor mean: an MLP over the policy's inputs ([e] or [e, sigma]), its group form `replicas.StackedMLP`."""

from __future__ import annotations

from torch import nn

from peglab.envs import task
from peglab.learning.nets import MEAN_OUTPUT_GAIN, ConcatMLP


def build(cfg) -> nn.Module:
    t = task(cfg.env.name)  # [e] or [e, sigma], one input per channel of each; one output per command
    return ConcatMLP(t.inputs(cfg.algo.integral_input), t.actions, cfg.net.actor, cfg.net.depth, cfg.net.activation,
                     cfg.net.init, MEAN_OUTPUT_GAIN)
