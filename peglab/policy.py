"""Actors and critics: each algorithm's mean comes from its entry in the registry (`peglab.algos.ALGOS[<name>].mean`).

Every actor is a TorchRL `ProbabilisticActor` over a Gaussian with state-independent log-std and an unsquashed mean
(the env clips). Its deterministic action is the mean, which `mean_module(actor)` exposes as a plain
`nn.Module` taking `(error, error_integral)` tensors, for the batched evaluation rollout.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

from peglab.algos import spec
from peglab.config import INITS, RunConfig
from peglab.constrained import ConstrainedPegMean, PIController
from peglab.stability.bounds import certified_bounds

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh}


def mlp(in_dim: int, out_dim: int, width: int, depth: int, activation: str) -> nn.Sequential:
    """`depth` hidden layers of `width` units (the paper's "3x32" is depth 3, width 32)."""
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, width), ACTIVATIONS[activation]()]
        d = width
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def policy_in_keys(cfg: RunConfig) -> list[str]:
    """What the policy (and the critic) reads: `[e]`, or `[e, sigma]` with the integral input (SPEC §3)."""
    return ["error", "error_integral"] if cfg.algo.integral_input else ["error"]


HIDDEN_GAIN = math.sqrt(2)  # baselines' mlp: ortho_init(np.sqrt(2)) on every hidden layer
MEAN_OUTPUT_GAIN = 0.01  # baselines' DiagGaussianPdType.pdfromlatent: the mean layer's init_scale
VALUE_OUTPUT_GAIN = 1.0  # baselines' policies.py: fc(vf_latent, 'vf', 1), init_scale 1.0


def init_mlp(net: nn.Sequential, scheme: str, output_gain: float) -> nn.Sequential:
    """Initialise `net`'s linear layers in place (SPEC §3); returns `net`.

    orthogonal: baselines PPO2's `ortho_init`, every hidden layer's weight orthogonal with gain sqrt(2), the output
    layer's with `output_gain`, all biases 0 (the weight's distribution is the same as baselines' SVD of a Gaussian
    matrix: a uniformly random semi-orthogonal matrix times the gain). torch_default: nn.Linear's own init, left
    as built (kaiming-uniform weights and uniform biases; with it PPO settles in a no-contact local optimum)."""
    if scheme == "torch_default":
        return net
    if scheme not in INITS:
        raise ValueError(f"config key 'net.init' = {str(scheme)!r} is invalid: allowed values are {', '.join(INITS)}")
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


def mlp_mean(cfg: RunConfig) -> nn.Module:
    return ConcatMLP(2 * len(policy_in_keys(cfg)), 2, cfg.net.actor, cfg.net.depth, cfg.net.activation,
                     cfg.net.init, MEAN_OUTPUT_GAIN)


class GaussianHead(nn.Module):
    """Wraps a mean module; adds a learned, state-independent log-std."""

    def __init__(self, mean: nn.Module, init_log_std: float):
        super().__init__()
        self.mean = mean
        self.log_std = nn.Parameter(torch.full((2,), float(init_log_std)))

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(*inputs)
        return loc, self.log_std.exp().expand_as(loc)


def constrained_mean(cfg: RunConfig) -> nn.Module:
    c = cfg.algo.constraint
    return ConstrainedPegMean(certified_bounds(cfg.env, c), hidden=(cfg.net.actor,) * cfg.net.depth,
                              in_scale=tuple(c.in_scale), init_std=c.init_std, bias=tuple(c.bias), alpha0=c.alpha0)


def pi_mean(cfg: RunConfig) -> nn.Module:
    g = cfg.algo.pi
    return PIController(g.kp, g.ki, g.bias)


def build_actor(cfg: RunConfig, device: torch.device) -> ProbabilisticActor:
    keys = policy_in_keys(cfg)
    head = GaussianHead(spec(cfg.algo.name).build_mean(cfg), cfg.algo.init_log_std)
    module = TensorDictModule(head, in_keys=keys, out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"],
                               distribution_class=IndependentNormal, return_log_prob=True)
    return actor.to(device)


def build_critic(cfg: RunConfig, device: torch.device) -> ValueOperator:
    keys = policy_in_keys(cfg)
    net = ConcatMLP(2 * len(keys), 1, cfg.net.critic, cfg.net.depth, cfg.net.activation, cfg.net.init,
                    VALUE_OUTPUT_GAIN)
    return ValueOperator(net, in_keys=keys).to(device)


class GaussianSample(nn.Module):
    """The actor's exploration step fused into one module: (loc, scale, action, log-prob) from the policy's inputs.

    Draws exactly as `ProbabilisticActor` does under exploration (IndependentNormal's rsample: eps from the global
    generator's `normal_()`, action = loc + eps * scale) and computes the log-prob with Normal's own formula, so a
    collector driven by it produces the same batch, bit for bit, with one module call per step instead of the
    distribution machinery (benchmarks/: ~25% of a 3x32 collection step)."""

    def __init__(self, head: GaussianHead):
        super().__init__()
        self.head = head

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        loc, scale = self.head(*inputs)
        eps = torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_()
        action = loc + eps * scale
        log_prob = -((action - loc) ** 2) / (2 * scale**2) - scale.log() - math.log(math.sqrt(2 * math.pi))
        return loc, scale, action, log_prob.sum(-1)


def collection_policy(actor: ProbabilisticActor, cfg: RunConfig) -> TensorDictModule:
    """The policy the training collector runs: `actor`'s parameters, its output keys, one fused module call."""
    out_keys = ["loc", "scale", "action", actor.log_prob_keys[0]]
    return TensorDictModule(GaussianSample(gaussian_head(actor)), in_keys=policy_in_keys(cfg), out_keys=out_keys)


def gaussian_head(actor: ProbabilisticActor) -> GaussianHead:
    return actor.module[0].module


def mean_module(actor: ProbabilisticActor) -> nn.Module:
    """The actor's deterministic action as an `nn.Module` of the policy's input tensors."""
    return gaussian_head(actor).mean


def action_std(actor: ProbabilisticActor) -> float:
    """exp(log_std), averaged over the two action dims."""
    return float(gaussian_head(actor).log_std.detach().exp().mean())
