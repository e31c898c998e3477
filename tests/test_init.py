"""Network initialisation: baselines PPO2's ortho_init by default, PyTorch's as an ablation (docs/learning.md)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from benchmarks.reference_ppo import ReferencePPO
from peglab.cli import compose
from peglab.learning.policy import build_actor, build_critic, gaussian_head

CPU = torch.device("cpu")


def linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def built(*overrides: str):
    cfg = compose(["progress=none", *overrides])
    torch.manual_seed(0)
    return build_actor(cfg, CPU), build_critic(cfg, CPU)


def assert_orthogonal(w: torch.Tensor, gain: float) -> None:
    """w / gain has orthonormal rows or columns, whichever are fewer (a semi-orthogonal matrix)."""
    q = w / gain
    gram = q @ q.T if q.shape[0] <= q.shape[1] else q.T @ q
    assert torch.allclose(gram, torch.eye(gram.shape[0]), atol=1e-5)


@pytest.mark.parametrize("algo", ["ppo", "ppo_tc"])
def test_orthogonal_init_is_baselines_ortho_init(algo):
    actor, critic = built(f"algo={algo}")
    n_in = 4 if algo == "ppo_tc" else 2
    mean_layers, value_layers = linears(gaussian_head(actor).mean), linears(critic)
    assert [layer.weight.shape for layer in mean_layers] == [(32, n_in), (32, 32), (32, 32), (2, 32)]
    for layers, out_gain in ((mean_layers, 0.01), (value_layers, 1.0)):
        for layer in layers[:-1]:
            assert_orthogonal(layer.weight.detach(), math.sqrt(2))
        assert_orthogonal(layers[-1].weight.detach(), out_gain)
        for layer in layers:
            assert torch.count_nonzero(layer.bias) == 0
    # by hand: a 2x32 output layer of gain 0.01 has rows of norm 0.01; a 32x32 hidden one, columns of norm sqrt 2
    out_rows = torch.linalg.vector_norm(mean_layers[-1].weight.detach(), dim=1)
    assert out_rows.tolist() == pytest.approx([0.01, 0.01], rel=1e-5)
    hidden_col = torch.linalg.vector_norm(mean_layers[1].weight.detach()[:, 0])
    assert float(hidden_col) == pytest.approx(math.sqrt(2), rel=1e-5)
    assert gaussian_head(actor).log_std.tolist() == [0.0, 0.0]


def test_torch_default_keeps_nn_linear_init():
    actor, critic = built("net.init=torch_default")
    layers = linears(gaussian_head(actor).mean.requires_grad_(False))
    assert all(torch.count_nonzero(layer.bias) > 0 for layer in layers)  # nn.Linear's uniform biases
    # kaiming-uniform: |w| <= 1/sqrt(fan_in); the orthogonal mean layer would be ~0.01 / sqrt(2) per entry
    assert float(layers[-1].weight.abs().max()) > 0.05
    for layer in layers:
        assert float(layer.weight.abs().max()) <= 1 / math.sqrt(layer.in_features) + 1e-6


def test_cppo_critic_is_orthogonal_and_its_constrained_mean_keeps_its_own_init():
    (actor_o, critic_o), (actor_t, _) = built("algo=cppo"), built("algo=cppo", "net.init=torch_default")
    for a, b in zip(gaussian_head(actor_o).parameters(), gaussian_head(actor_t).parameters(), strict=True):
        assert torch.equal(a, b)  # the constrained mean never reads net.init (docs/ppo-vs-baselines.md)
    value_layers = linears(critic_o)
    for layer in value_layers[:-1]:
        assert_orthogonal(layer.weight.detach(), math.sqrt(2))
    assert_orthogonal(value_layers[-1].weight.detach(), 1.0)


@pytest.mark.parametrize("init", ["orthogonal", "torch_default"])
def test_the_reference_starts_from_peglabs_weights(init):
    cfg = compose(["progress=none", f"net.init={init}"])
    actor, critic = built(f"net.init={init}")
    ref = ReferencePPO(cfg)
    ours = [*gaussian_head(actor).mean.parameters(), *critic.parameters()]
    theirs = [*ref.actor.parameters(), *ref.critic.parameters()]
    for a, b in zip(ours, theirs, strict=True):
        assert torch.equal(a, b)
