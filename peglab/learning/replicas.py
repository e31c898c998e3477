"""Replicate groups: the networks of K seeds as one module whose parameters are the seeds' stacked parameters.

A group module is built from K solo modules (each initialised from its own seed, exactly as a lone cell would be)
and computes all K of them in one call. Its inputs carry the seeds in blocks along their first dimension: rows
[k N / K, (k + 1) N / K) belong to seed k (a [K n] env batch, a [K n, T] collected batch, a [K, m] minibatch).

Its parameters are in the solo module's order, each the stack over seeds of the solo parameter (`[K, *shape]`), so
an elementwise optimiser (Adam) on them is K independent optimisers, and replica k's slice of any parameter or
optimiser state is the solo one: checkpoints stay per seed, in the solo format (`solo_state`).

    StackedMLP     the MLPs (PPO's actor mean, every critic): batched matmuls, `torch.baddbmm` per layer
    StackedModule  any other module (the PI controller): `torch.func.vmap` over `functional_call`
    a mean's own   a mean class names its group form as `stacked` (C-PPO's: algos.cppo_mean.StackedConstrainedMean)
                   (on the MLP baddbmm is the faster of the two: benchmarks/stacking.py, docs/performance.md)
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.func import functional_call, stack_module_state, vmap

from peglab.learning.nets import ConcatMLP
from peglab.runtime import speedups


def blocks(x: torch.Tensor, k: int) -> torch.Tensor:
    """[N, ..., d] -> [K, N ... / K, d]: seed k's rows as the k-th block (a view where possible)."""
    return x.reshape(k, -1, x.shape[-1])


class Stacked(nn.Module):
    """The common part: K replicas of `solos[0]`'s kind, parameters stacked in the solo order."""

    def __init__(self, solos: list[nn.Module]):
        super().__init__()
        if not solos:
            raise ValueError("a replicate group needs at least one module")
        self.k = len(solos)
        # the solo layout (names, shapes, buffers); in a list, so that its parameters are not the group's
        self._template = [copy.deepcopy(solos[0])]

    def solo_state(self, i: int) -> dict[str, torch.Tensor]:
        """Replica i's state dict in the solo module's keys (a copy, detached)."""
        template = self._template[0]
        state = template.state_dict()
        params = dict(zip((n for n, _ in template.named_parameters()), self.parameters(), strict=True))
        return {name: (params[name][i] if name in params else value).detach().clone()
                for name, value in state.items()}


class StackedMLP(Stacked):
    """K `ConcatMLP`s (y = MLP(concat(inputs))) as batched matmuls: h <- act(b + h W^T) per layer, per replica."""

    def __init__(self, solos: list[nn.Module]):
        super().__init__(solos)
        seq = [s.net for s in solos]
        linears = [i for i, m in enumerate(seq[0]) if isinstance(m, nn.Linear)]
        self.acts = nn.ModuleList([copy.deepcopy(seq[0][i + 1]) for i in linears[:-1]])
        params = []
        for i in linears:  # in the solo order: net.i.weight, net.i.bias
            params.append(nn.Parameter(torch.stack([s[i].weight.detach() for s in seq]).clone()))
            params.append(nn.Parameter(torch.stack([s[i].bias.detach() for s in seq]).clone()))
        self.params = nn.ParameterList(params)

        self._cache_layers()

    def _cache_layers(self) -> None:
        """(W, b, activation) per layer as plain references: ParameterList and ModuleList lookups cost more than
        a 3x32 layer's matmul (the parameters are updated in place, so the references stay the ones trained)."""
        n = len(self.params) // 2
        self._layers = [(self.params[2 * j], self.params[2 * j + 1], self.acts[j] if j < n - 1 else None)
                        for j in range(n)]

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        self._cache_layers()
        return out

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        x = torch.cat(inputs, dim=-1) if len(inputs) > 1 else inputs[0]
        lead = x.shape[:-1]
        h = blocks(x, self.k)
        for W, b, act in self._layers:
            h = torch.baddbmm(b.unsqueeze(1), h, W.transpose(1, 2))
            if act is not None:
                h = act(h)
        return h.reshape(*lead, h.shape[-1])


class StackedModule(Stacked):
    """Any module's K replicas: `vmap` of `functional_call` over the stacked parameters and buffers."""

    def __init__(self, solos: list[nn.Module]):
        super().__init__(solos)
        params, buffers = stack_module_state(solos)
        self._names = list(params)
        self.params = nn.ParameterList([nn.Parameter(params[n].detach().clone()) for n in self._names])
        self._buffer_names = list(buffers)
        for j, n in enumerate(self._buffer_names):
            self.register_buffer(f"stacked_buffer_{j}", buffers[n].clone())
        base = copy.deepcopy(solos[0])
        self._base = [base]  # not a submodule: its own parameters are never used (functional_call replaces them)

        def call(p, b, *xs):
            return functional_call(self._base[0], (p, b), xs)

        self._vcall = vmap(call)

    def _apply(self, fn, recurse=True):  # keep the functional base on the module's device
        out = super()._apply(fn, recurse)
        self._base[0]._apply(fn, recurse)
        return out

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        lead = inputs[0].shape[:-1]
        params = dict(zip(self._names, self.params, strict=True))
        buffers = {n: getattr(self, f"stacked_buffer_{j}") for j, n in enumerate(self._buffer_names)}
        out = self._vcall(params, buffers, *(blocks(x, self.k) for x in inputs))
        return out.reshape(*lead, out.shape[-1])


def stack(solos: list[nn.Module]) -> Stacked:
    """The group module of these solo modules: batched matmuls where peglab has them (its MLPs; a mean class's
    `stacked`: C-PPO's; the speed-up `speedups.batched_matmuls`), vmap of the solo module otherwise (the PI
    controller, any new mean, and every module with that switch off)."""
    kind = type(solos[0])
    if any(type(s) is not kind for s in solos):
        kinds = sorted({type(s).__name__ for s in solos})
        raise ValueError(f"a replicate group stacks modules of one kind, not {kinds}")
    if not speedups.on("batched_matmuls"):  # the plain path: vmap of the solo module, whatever it is
        return StackedModule(solos)
    if kind is ConcatMLP:
        return StackedMLP(solos)
    group_form = getattr(kind, "stacked", None)  # a mean's own batched form (C-PPO's)
    return group_form(solos) if group_form is not None else StackedModule(solos)
