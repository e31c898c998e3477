"""PPO's actor mean: an MLP over the policy's inputs ([e] or [e, sigma]), its group form `replicas.StackedMLP`."""

from __future__ import annotations

from torch import nn

from peglab.nets import MEAN_OUTPUT_GAIN, ConcatMLP


def build(cfg) -> nn.Module:
    inputs = 4 if cfg.algo.integral_input else 2  # [e] or [e, sigma], two channels each
    return ConcatMLP(inputs, 2, cfg.net.actor, cfg.net.depth, cfg.net.activation, cfg.net.init, MEAN_OUTPUT_GAIN)
