"""Replicate groups: the networks of K seeds as one module whose parameters are the seeds' stacked parameters.

A group module is built from K solo modules (each initialised from its own seed, exactly as a lone cell would be)
and computes all K of them in one call. Its inputs carry the seeds in blocks along their first dimension: rows
[k N / K, (k + 1) N / K) belong to seed k (a [K n] env batch, a [K n, T] collected batch, a [K, m] minibatch).

Its parameters are in the solo module's order, each the stack over seeds of the solo parameter (`[K, *shape]`), so
an elementwise optimiser (Adam) on them is K independent optimisers, and replica k's slice of any parameter or
optimiser state is the solo one: checkpoints stay per seed, in the solo format (`solo_state`).

    StackedMLP     the MLPs (PPO's actor mean, every critic): batched matmuls, `torch.baddbmm` per layer
    StackedConstrainedMean  C-PPO's constrained mean: the same, batched matmuls per replica
    StackedModule  any other module (the PI controller): `torch.func.vmap` over `functional_call`
                   (benchmarks/stacking.py measured both on the MLP: baddbmm 1.68x faster at 3x32, 1.12x at 3x256)
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call, stack_module_state, vmap

from peglab.activations import tanh
from peglab.constrained import ConstrainedPegMean
from peglab.nets import ConcatMLP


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


class StackedConstrainedMean(Stacked):
    """K C-PPO means (`peglab.constrained.ConstrainedPegMean`) as batched matmuls: the same formula, per replica
    (vmap of the solo module measured 0.6x a lone C-PPO cell's training throughput at 3x32; this, ~1.0x)."""

    def __init__(self, solos: list[nn.Module]):
        super().__init__(solos)
        names = [n for n, _ in solos[0].named_parameters()]
        per_seed = [dict(s.named_parameters()) for s in solos]
        self.params = nn.ParameterList([nn.Parameter(torch.stack([p[n].detach() for p in per_seed]).clone())
                                        for n in names])
        self._index = {n: i for i, n in enumerate(names)}
        first = solos[0]
        for name in ("lam", "h_lo", "h_span"):  # the certified set: the same for every seed of a cell
            self.register_buffer(name, getattr(first, name).clone())
        self._depth = len(first.N[0].V)
        self._scales = [float(n.s) for n in first.N]
        self._cache()

    def _cache(self) -> None:
        p = lambda name: self.params[self._index[name]]  # noqa: E731
        self._channels = [([p(f"N.{c}.V.{j}") for j in range(self._depth)],
                           [p(f"N.{c}.b.{j}") for j in range(self._depth)], p(f"N.{c}.v_out"), self._scales[c])
                          for c in range(2)]
        self._b, self._mix = p("b"), p("mix")

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        self._cache()
        return out

    @staticmethod
    def _monotone(r: torch.Tensor, Vs, bs, v_out, s: float) -> torch.Tensor:
        """MonotoneMLP1D.forward per replica: r [K, M] -> [K, M]."""
        Ws = [F.softplus(V) for V in Vs]  # [K, out, in]
        w = F.softplus(v_out)  # [K, d]
        P = w.unsqueeze(1)
        for W in reversed(Ws):
            P = torch.bmm(P, W)  # the path sum w^T W_L ... W_1 per replica, [K, 1, 1] at the end
        h = (r / s).unsqueeze(-1)
        for W, b in zip(Ws, bs, strict=True):
            h = tanh(torch.baddbmm(b.unsqueeze(1), h, W.transpose(1, 2)))
        return s * torch.bmm(h, w.unsqueeze(-1)).squeeze(-1) / P.reshape(-1, 1)

    def forward(self, error: torch.Tensor, error_integral: torch.Tensor) -> torch.Tensor:
        lead = error.shape[:-1]
        e, sig = blocks(error, self.k), blocks(error_integral, self.k)
        r = e + self.lam * sig
        m = torch.sigmoid(self._mix).unsqueeze(1)
        n = torch.stack([self._monotone(r[..., c], *self._channels[c]) for c in range(2)], -1)
        out = self._b.unsqueeze(1) + self.h_lo * r + self.h_span * m * n
        return out.reshape(*lead, 2)


def stack(solos: list[nn.Module]) -> Stacked:
    """The group module of these solo modules: batched matmuls where peglab has them (its MLPs, C-PPO's mean),
    vmap of the solo module otherwise (the PI controller, any new mean)."""
    if all(type(s) is ConcatMLP for s in solos):
        return StackedMLP(solos)
    if all(type(s) is ConstrainedPegMean for s in solos):
        return StackedConstrainedMean(solos)
    return StackedModule(solos)
