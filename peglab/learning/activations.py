"""tanh as every peglab network computes it: 2 sigmoid(2x) - 1 forward, (1 - y^2) g backward.

torch's CPU `tanh` kernel is an accurate but slow vector routine (many times a multiply, a large share of a narrow
net's PPO update: docs/performance.md), and inductor compiles `tanh` to the same routine. tanh(x) =
2 sigmoid(2x) - 1 is the same function; its float32 value is within 1.8e-7 of the exact tanh everywhere
(torch.tanh's own: 5.4e-8; tests/test_compiling.py checks it on a dense grid), and sigmoid's kernel is several times
faster, eager and compiled. The backward is tanh's own, g (1 - y^2) from the saved output (what `tanh_backward`
computes), written as an autograd Function so that autograd records one node, not the four ops of the formula
(through plain autograd the formula made the update slower).

Three paths to the same numbers, by what the call needs: no gradient (collection, the rollout) the formula alone; a
gradient in eager torch a classic Function (`forward(ctx, x)`; the `setup_context` form binds its arguments with
`inspect.signature` on every call, a cost per call: docs/performance.md); under torch.func transforms (the audit's
vmap(jacrev)) or torch.compile the `setup_context` form, which both require.
"""

from __future__ import annotations

import torch
from torch import nn

from peglab.runtime import speedups


def _tanh_value(x: torch.Tensor) -> torch.Tensor:
    return torch.sigmoid(2 * x) * 2 - 1


class _Tanh(torch.autograd.Function):
    """For eager autograd: no argument binding per call."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = _tanh_value(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return grad * (1 - y * y)


class _TanhTransformable(torch.autograd.Function):
    """For torch.func transforms and torch.compile (both need `setup_context`)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        return _tanh_value(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    backward = staticmethod(_Tanh.backward)  # the same: g (1 - y^2) from the saved output


def tanh(x: torch.Tensor) -> torch.Tensor:
    """tanh(x), as 2 sigmoid(2x) - 1 with tanh's backward (module docstring); torch.tanh with the speed-up
    `speedups.sigmoid_tanh` off."""
    if not speedups.active().sigmoid_tanh:
        return torch.tanh(x)
    if torch.compiler.is_compiling() or torch._C._are_functorch_transforms_active():
        return _TanhTransformable.apply(x)
    if not (torch.is_grad_enabled() and x.requires_grad):
        return _tanh_value(x)
    return _Tanh.apply(x)


class Tanh(nn.Module):
    """`nn.Tanh` computed by `tanh` above."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return tanh(x)
