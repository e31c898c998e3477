"""The unconstrained networks: MLPs with the fast tanh, their initialisation, and `ConcatMLP` (an MLP over its
inputs concatenated), PPO's actor mean and every critic. A leaf (torch, peglab.learning.activations and names), so the
stacked (group) forms in peglab.learning.replicas import it without importing the policy."""

from __future__ import annotations

import math

import torch
from torch import nn

from peglab import names
from peglab.learning.activations import Tanh

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": Tanh}  # peglab.learning.activations: the fast tanh


def mlp(in_dim: int, out_dim: int, width: int, depth: int, activation: str) -> nn.Sequential:
    """`depth` hidden layers of `width` units (the paper's "3x32" is depth 3, width 32)."""
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, width), ACTIVATIONS[activation]()]
        d = width
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


HIDDEN_GAIN = math.sqrt(2)  # baselines' mlp: ortho_init(np.sqrt(2)) on every hidden layer
MEAN_OUTPUT_GAIN = 0.01  # baselines' DiagGaussianPdType.pdfromlatent: the mean layer's init_scale
VALUE_OUTPUT_GAIN = 1.0  # baselines' policies.py: fc(vf_latent, 'vf', 1), init_scale 1.0


def init_mlp(net: nn.Sequential, scheme: str, output_gain: float) -> nn.Sequential:
    """Initialise `net`'s linear layers in place (docs/ppo-vs-baselines.md); returns `net`.

    orthogonal: baselines PPO2's `ortho_init`, every hidden layer's weight orthogonal with gain sqrt(2), the output
    layer's with `output_gain`, all biases 0 (the weight's distribution is the same as baselines' SVD of a Gaussian
    matrix: a uniformly random semi-orthogonal matrix times the gain). torch_default: nn.Linear's own init, left
    as built (kaiming-uniform weights and uniform biases; with it PPO settles in a no-contact local optimum)."""
    if scheme == "torch_default":
        return net
    if scheme not in names.NET_INITS:
        raise ValueError(f"config key 'net.init' = {str(scheme)!r} is invalid: allowed values are "
                         f"{', '.join(names.NET_INITS)}")
    linears = [m for m in net if isinstance(m, nn.Linear)]
    for layer in linears:
        nn.init.orthogonal_(layer.weight, gain=output_gain if layer is linears[-1] else HIDDEN_GAIN)
        nn.init.zeros_(layer.bias)
    return net


class ConcatMLP(nn.Module):
    """y = MLP(concat(inputs)): the unconstrained networks of PPO's actor mean and of every critic."""

    def __init__(self, n_in: int, n_out: int, width: int, depth: int, activation: str, init: str,
                 output_gain: float):
        super().__init__()
        self.net = init_mlp(mlp(n_in, n_out, width, depth, activation), init, output_gain)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat(inputs, dim=-1))
