"""Actors and critics: each algorithm's mean comes from its entry in the registry (`peglab.algos.REGISTRY[<name>]`).

Every actor is a TorchRL `ProbabilisticActor` over a Gaussian with state-independent log-std and an unsquashed mean
(the env clips). Its deterministic action is the mean, which `mean_module(actor)` exposes as a plain
`nn.Module` taking `(error, error_integral)` tensors, for the batched evaluation rollout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

from peglab.algos import spec
from peglab.config import RunConfig
from peglab.envs import task
from peglab.learning import replicas
from peglab.learning.nets import VALUE_OUTPUT_GAIN, ConcatMLP
from peglab.runtime import speedups


def policy_in_keys(cfg: RunConfig) -> list[str]:
    """What the policy (and the critic) reads: the task's `[e]`, or `[e, sigma]` with the integral input."""
    return task(cfg.env.name).observation_keys(cfg.algo.integral_input)


class GaussianHead(nn.Module):
    """Wraps a mean module; adds a learned, state-independent log-std."""

    def __init__(self, mean: nn.Module, init_log_std: float, actions: int):
        super().__init__()
        self.mean = mean
        self.log_std = nn.Parameter(torch.full((actions,), float(init_log_std)))

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(*inputs)
        return loc, self.log_std.exp().expand_as(loc)


def build_actor(cfg: RunConfig, device: torch.device) -> ProbabilisticActor:
    # an algorithm evaluated as built (no learner: PI) has no algo.init_log_std; its head is never sampled
    log_std = 0.0 if cfg.algo.init_log_std is None else cfg.algo.init_log_std
    head = GaussianHead(spec(cfg.algo.name).build_mean(cfg), log_std, task(cfg.env.name).actions)
    return _wrap_actor(head, cfg, device)


def build_critic(cfg: RunConfig, device: torch.device) -> ValueOperator:
    inputs = task(cfg.env.name).inputs(cfg.algo.integral_input)
    net = ConcatMLP(inputs, 1, cfg.net.critic, cfg.net.depth, cfg.net.activation, cfg.net.init, VALUE_OUTPUT_GAIN)
    return ValueOperator(net, in_keys=policy_in_keys(cfg)).to(device)


class GroupGaussianHead(nn.Module):
    """K seeds' Gaussian heads as one module (peglab.learning.replicas): the stacked means and a [K, actions] log-std.

    Parameters in the solo head's order (the mean's, then log_std), each stacked over seeds."""

    def __init__(self, heads: list[GaussianHead]):
        super().__init__()
        self.k = len(heads)
        self.mean = replicas.stack([h.mean for h in heads])
        self.log_std = nn.Parameter(torch.stack([h.log_std.detach() for h in heads]).clone())

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(*inputs)
        per_seed = replicas.blocks(loc, self.k)
        scale = self.log_std.exp().unsqueeze(1).expand_as(per_seed).reshape(loc.shape)
        return loc, scale

    def solo_state(self, i: int) -> dict[str, torch.Tensor]:
        """Seed i's head in the solo `GaussianHead`'s keys."""
        state = {f"mean.{k}": v for k, v in self.mean.solo_state(i).items()}
        state["log_std"] = self.log_std[i].detach().clone()
        return state


def seed_noise(loc: torch.Tensor, generators: list[torch.Generator]) -> torch.Tensor:
    """Standard normal noise shaped as `loc`, seed k's block of rows from `generators[k]`."""
    if len(generators) == 1:
        return torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_(generator=generators[0])
    per_seed = replicas.blocks(loc, len(generators))
    return torch.cat([torch.empty(per_seed.shape[1:], dtype=loc.dtype, device=loc.device).normal_(generator=g)
                      for g in generators]).reshape(loc.shape)


class GaussianSample(nn.Module):
    """The actor's exploration step fused into one module: (loc, scale, action, log-prob) from the policy's inputs.

    Draws as `ProbabilisticActor` does under exploration (IndependentNormal's rsample: action = loc + eps * scale),
    with seed k's eps from seed k's own generator (`generators[k]`, seed k's block of rows), and computes the
    log-prob with Normal's own formula: one module call per step instead of the distribution machinery, a large share
    of a narrow net's collection step (docs/performance.md)."""

    def __init__(self, head: nn.Module, generators: list[torch.Generator]):
        super().__init__()
        self.head = head
        self.generators = generators

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        loc, scale = self.head(*inputs)
        action = loc + seed_noise(loc, self.generators) * scale
        log_prob = -((action - loc) ** 2) / (2 * scale**2) - scale.log() - math.log(math.sqrt(2 * math.pi))
        return loc, scale, action, log_prob.sum(-1)


class CollectionPolicy(TensorDictModuleBase):
    """A module of tensors read from and written to the collector's TensorDict, without TensorDictModule's
    dispatch, key checks and output selection: the same entries, fewer Python calls per collection step
    (docs/performance.md; tests/test_collection.py checks the batches bit for bit)."""

    def __init__(self, module: nn.Module, in_keys: list[str], out_keys: list[str]):
        super().__init__()
        self.module, self.in_keys, self.out_keys = module, list(in_keys), list(out_keys)

    def forward(self, tensordict):
        outputs = self.module(*(tensordict.get(k) for k in self.in_keys))
        for key, value in zip(self.out_keys, outputs, strict=True):
            tensordict.set(key, value)
        return tensordict


def collection_policy(actor: ProbabilisticActor, cfg: RunConfig, generators: list[torch.Generator]
                      ) -> CollectionPolicy:
    """The policy the training collector runs: `actor`'s parameters, its output keys, one fused module call; the
    exploration noise of seed k from `generators[k]`. Never compiled: compiled, its networks (the noise must stay
    eager, drawn from each seed's generator) made the collection slower, a compiled call's overhead outweighing the
    80-row matmuls it fuses (docs/performance.md)."""
    out_keys = ["loc", "scale", "action", actor.log_prob_keys[0]]
    if not speedups.on("fused_exploration"):
        return PlainExploration(actor, generators, out_keys)
    return CollectionPolicy(GaussianSample(gaussian_head(actor), generators), policy_in_keys(cfg), out_keys)


class PlainExploration(TensorDictModuleBase):
    """The collection policy's plain path (`speedups.fused_exploration` off): the actor's Gaussian head as its
    TensorDictModule, the noisy action loc + eps scale (seed k's eps from `generators[k]`, as `GaussianSample`'s),
    its log-prob from IndependentNormal, as ProbabilisticActor computes it."""

    def __init__(self, actor: ProbabilisticActor, generators: list[torch.Generator], out_keys: list[str]):
        super().__init__()
        self.head = actor.module[0]  # TensorDictModule(GaussianHead): the policy's inputs -> loc, scale
        self.generators, self.in_keys, self.out_keys = generators, list(self.head.in_keys), list(out_keys)

    def forward(self, tensordict):
        tensordict = self.head(tensordict)
        loc, scale = tensordict.get("loc"), tensordict.get("scale")
        action = loc + seed_noise(loc, self.generators) * scale
        tensordict.set("action", action)
        tensordict.set(self.out_keys[-1], IndependentNormal(loc, scale).log_prob(action))
        return tensordict


def _wrap_actor(head: nn.Module, cfg: RunConfig, device: torch.device) -> ProbabilisticActor:
    module = TensorDictModule(head, in_keys=policy_in_keys(cfg), out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"],
                               distribution_class=IndependentNormal, return_log_prob=True)
    return actor.to(device)


@dataclass
class Group:
    """A replicate group's networks: the stacked actor and critic that train, and one solo actor and critic per
    seed that receive seed k's parameters on demand (`sync_solo`) for checkpoints and the stability audit."""

    actor: ProbabilisticActor
    critic: ValueOperator
    solo_actors: list[ProbabilisticActor]
    solo_critics: list[ValueOperator]
    generators: list[torch.Generator]  # seed k's exploration noise and minibatch order, after its init's draws

    @property
    def k(self) -> int:
        return len(self.solo_actors)

    def params(self) -> list[nn.Parameter]:
        """The trained parameters, in the solo order (actor's, then critic's), each stacked over seeds."""
        return list(self.actor.parameters()) + list(self.critic.parameters())

    def sync_solo(self, i: int) -> tuple[ProbabilisticActor, ValueOperator]:
        """Seed i's solo actor and critic holding its current parameters."""
        gaussian_head(self.solo_actors[i]).load_state_dict(gaussian_head(self.actor).solo_state(i))
        self.solo_critics[i].module.load_state_dict(self.critic.module.solo_state(i))
        return self.solo_actors[i], self.solo_critics[i]


def noise_generator(seed: int, device: torch.device) -> torch.Generator:
    """Seed `seed`'s training generator on `device`, continuing the stream its init drew from (call right after
    building its networks under `torch.manual_seed(seed)`): the draws a lone cell makes from the global
    generators, now its own, so that no other seed of a group can move them."""
    gen = torch.Generator(device=device)
    if device.type == "cpu":
        gen.set_state(torch.get_rng_state())
    else:  # the networks are initialised on the CPU: the device's own stream is untouched
        gen.manual_seed(seed)
    return gen


def build_group(cfgs: list[RunConfig], device: torch.device,
                states: list[dict[str, Any] | None] | None = None) -> Group:
    """The group of these seeds' cells (one config per seed, equal but for `seed`): each seed's networks are
    initialised under `torch.manual_seed(seed)` exactly as a lone cell's, or loaded from `states[k]` (a checkpoint's
    "actor" and "critic"), then stacked."""
    states = states or [None] * len(cfgs)
    solo_actors, solo_critics, generators = [], [], []
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        for cfg, state in zip(cfgs, states, strict=True):
            torch.manual_seed(cfg.seed)
            actor, critic = build_actor(cfg, device), build_critic(cfg, device)
            generators.append(noise_generator(cfg.seed, device))
            if state is not None:
                actor.load_state_dict(state["actor"])
                critic.load_state_dict(state["critic"])
            solo_actors.append(actor)
            solo_critics.append(critic)
    head = GroupGaussianHead([gaussian_head(a) for a in solo_actors])
    group_actor = _wrap_actor(head, cfgs[0], device)
    stacked_critic = replicas.stack([c.module for c in solo_critics])
    group_critic = ValueOperator(stacked_critic, in_keys=policy_in_keys(cfgs[0])).to(device)
    return Group(group_actor, group_critic, solo_actors, solo_critics, generators)


def gaussian_head(actor: ProbabilisticActor) -> GaussianHead:
    return actor.module[0].module


def mean_module(actor: ProbabilisticActor) -> nn.Module:
    """The actor's deterministic action as an `nn.Module` of the policy's input tensors."""
    return gaussian_head(actor).mean


def action_std(actor: ProbabilisticActor) -> list[float]:
    """exp(log_std), averaged over the action's dims, per seed of the actor (one value for a solo actor)."""
    log_std = gaussian_head(actor).log_std.detach()
    return log_std.exp().reshape(-1, log_std.shape[-1]).mean(-1).tolist()
