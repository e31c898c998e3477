"""The PI controller as a policy mean: u_c = bias_c + kp_c e_c + ki_c sigma_c, no parameters (its group form:
vmap of the solo module, peglab.learning.replicas.StackedModule)."""

from __future__ import annotations

import torch
from torch import nn


class PIController(nn.Module):
    """u_c = bias_c + kp_c e_c + ki_c sigma_c: the classical baseline, as a policy mean with no parameters."""

    def __init__(self, kp, ki, bias):
        """Gains as [2] (one controller) or [N, 2] (one per trajectory of a batch)."""
        super().__init__()
        for name, v in (("kp", kp), ("ki", ki), ("bias", bias)):
            self.register_buffer(name, torch.as_tensor(v, dtype=torch.float32).clone())

    def forward(self, error: torch.Tensor, error_integral: torch.Tensor) -> torch.Tensor:
        return self.bias + self.kp * error + self.ki * error_integral


def build(cfg) -> PIController:
    g = cfg.algo.pi
    return PIController(g.kp, g.ki, g.bias)
