"""C-PPO's constrained actor mean (docs/cppo-variants.md): slope bounds that hold for every input, by construction.

Per channel c: r_c = e_c + lam_c sigma_c and u_c = b_c + h_lo r_c + (h_hi - h_lo) m_c N_c(r_c), where N_c is a
monotone MLP with 0 < N_c' <= 1 everywhere (non-negative weights, tanh, output divided by the path sum) and
m_c = sigmoid(mix_c) in (0, 1). Hence du_c/de_c in [h_lo, h_hi], du_c/dsigma_c = lam_c du_c/de_c, and the cross
terms are exactly zero, whatever the parameters: PPO's updates can never leave the certified set. With a lam range
(cppo_lam) lam_c = lam_lo + (lam_hi - lam_lo) sigmoid(lam_mix_c) is a parameter too, starting at the nominal lam.
Its group form is `StackedConstrainedMean` (`ConstrainedPegMean.stacked`, peglab.learning.replicas).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from peglab.algos.cppo import certified_set
from peglab.learning.activations import tanh
from peglab.learning.frozen import current_scope
from peglab.learning.replicas import Stacked, blocks
from peglab.runtime import speedups
from peglab.stability.bounds import CertifiedBounds


class WeightCache:
    """The monotone nets' derived weights (softplus of the raw ones and the path sum) kept between the calls of one
    `peglab.learning.frozen.frozen_weights` scope (a rollout, a collector batch), derived afresh in each new scope: at
    wide nets the softplus of the weights costs more per call than the matmuls (docs/performance.md). Never used outside
    a scope, where autograd records (the PPO loss), under torch.func transforms (the audit's Jacobians) or while
    compiling. The same function of the same tensors, so the same numbers (tests/test_cppo_mean.py); the speed-up
    `speedups.weight_cache`."""

    def __init__(self):
        self._key: tuple | None = None
        self._value = None

    @staticmethod
    def scope() -> int | None:
        """The frozen scope to cache in, or None where the cache is not used."""
        if (not speedups.on("weight_cache") or torch.is_grad_enabled() or torch.compiler.is_compiling()
                or torch._C._functorch.maybe_current_level() is not None):
            return None
        return current_scope()

    def get(self, params, compute):
        scope = self.scope()
        if scope is None:
            return compute()
        key = (scope, *((id(p), p.data_ptr(), p.dtype, p.device) for p in params))
        if key != self._key:
            self._key, self._value = None, compute()
            self._key = key
        return self._value


class MonotoneMLP1D(nn.Module):
    """N: R -> R with 0 < N'(r) <= 1 for all r (docs/cppo-variants.md, "The structure")."""

    def __init__(self, hidden: tuple[int, ...], in_scale: float = 1.0, init_std: float = 0.5):
        super().__init__()
        dims = (1, *hidden)
        shapes = zip(dims[1:], dims[:-1], strict=True)
        self.V = nn.ParameterList([nn.Parameter(torch.randn(o, i) * init_std) for o, i in shapes])
        self.b = nn.ParameterList([nn.Parameter(torch.zeros(o)) for o in dims[1:]])  # zero bias: N'(0) = 1
        self.v_out = nn.Parameter(torch.randn(dims[-1]) * init_std)
        self.s = float(in_scale)  # input scale; the slope bound does not depend on it
        self._weights = WeightCache()

    def derived(self) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        """(softplus(V_j) per layer, softplus(v_out), the path sum w^T W_L ... W_1 of shape (1,))."""
        Ws = [F.softplus(V) for V in self.V]
        w = F.softplus(self.v_out)
        P = w
        for W in reversed(Ws):
            P = P @ W
        return Ws, w, P

    def forward(self, r: torch.Tensor) -> torch.Tensor:
        Ws, w, P = self._weights.get((*self.V, self.v_out), self.derived)
        h = (r / self.s).unsqueeze(-1)
        for W, b in zip(Ws, self.b, strict=True):
            h = tanh(h @ W.T + b)
        return self.s * (h @ w) / P.squeeze(-1)


class ConstrainedPegMean(nn.Module):
    """u = [b_x + H_x(e_x + lam_x sigma_x), b_z + H_z(e_f + lam_z sigma_f)] with certified slopes."""

    def __init__(self, bounds: CertifiedBounds, hidden: tuple[int, ...], in_scale=(1.0, 5.0), init_std=0.5,
                 bias=(2.0, 0.0), alpha0=0.3):
        super().__init__()
        self.bounds = bounds
        self.register_buffer("lam", torch.tensor(bounds.lam))
        self.register_buffer("h_lo", torch.tensor(bounds.h_lo))
        self.register_buffer("h_span", torch.tensor(bounds.h_hi) - torch.tensor(bounds.h_lo))
        self.N = nn.ModuleList([MonotoneMLP1D(hidden, s, init_std) for s in in_scale])
        self.b = nn.Parameter(torch.tensor([float(v) for v in bias]))
        self.mix = nn.Parameter(torch.logit(torch.tensor([alpha0, alpha0])))  # the gain knob, in (0, 1)
        if bounds.learned_lam:  # cppo_lam: lam in [lam_lo, lam_hi], from the nominal
            lo, hi = torch.tensor(bounds.lam_lo), torch.tensor(bounds.lam_hi)
            self.register_buffer("lam_lo", lo)
            self.register_buffer("lam_span", hi - lo)
            self.lam_mix = nn.Parameter(torch.logit((self.lam - lo) / (hi - lo)))

    def integral_ratio(self) -> torch.Tensor:
        """lam per channel: the nominal buffer, or the learned one within its certified range."""
        return _ratio(self.lam, getattr(self, "lam_mix", None), getattr(self, "lam_lo", None),
                      getattr(self, "lam_span", None))

    def forward(self, error: torch.Tensor, error_integral: torch.Tensor) -> torch.Tensor:
        r = error + self.integral_ratio() * error_integral
        m = torch.sigmoid(self.mix)
        n = torch.stack([self.N[0](r[..., 0]), self.N[1](r[..., 1])], -1)
        return self.b + self.h_lo * r + self.h_span * m * n

    def knobs(self) -> dict[str, float]:
        """Its gain knobs m_c = sigmoid(mix_c) in (0, 1), for `peglab knobs`: the slope is h_lo + (h_hi - h_lo) m N'."""
        m = torch.sigmoid(self.mix.detach())
        out = {"m_x": float(m[0]), "m_f": float(m[1])}
        if hasattr(self, "lam_mix"):
            rel = (self.integral_ratio().detach() / self.lam).tolist()
            out |= {"lam_rel_x": rel[0], "lam_rel_f": rel[1]}  # the learned lam over the nominal
        return out


def _ratio(lam, lam_mix, lam_lo, lam_span) -> torch.Tensor:
    return lam if lam_mix is None else lam_lo + lam_span * torch.sigmoid(lam_mix)


class StackedConstrainedMean(Stacked):
    """K C-PPO means (`ConstrainedPegMean`) as batched matmuls: the same formula, per replica
    (vmap of the solo module trains slower than a lone C-PPO cell; this, as fast: docs/performance.md)."""

    def __init__(self, solos: list[nn.Module]):
        super().__init__(solos)
        names = [n for n, _ in solos[0].named_parameters()]
        per_seed = [dict(s.named_parameters()) for s in solos]
        self.params = nn.ParameterList([nn.Parameter(torch.stack([p[n].detach() for p in per_seed]).clone())
                                        for n in names])
        self._index = {n: i for i, n in enumerate(names)}
        first = solos[0]
        for name in ("lam", "h_lo", "h_span", "lam_lo", "lam_span"):  # the certified set: every seed's of a cell
            if hasattr(first, name):
                self.register_buffer(name, getattr(first, name).clone())
        self._depth = len(first.N[0].V)
        self._scales = [float(n.s) for n in first.N]
        self._weights = [WeightCache(), WeightCache()]  # per channel
        self._cache()

    def _cache(self) -> None:
        p = lambda name: self.params[self._index[name]]  # noqa: E731
        self._channels = [([p(f"N.{c}.V.{j}") for j in range(self._depth)],
                           [p(f"N.{c}.b.{j}") for j in range(self._depth)], p(f"N.{c}.v_out"), self._scales[c])
                          for c in range(2)]
        self._b, self._mix = p("b"), p("mix")
        self._lam_mix = p("lam_mix") if "lam_mix" in self._index else None

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        self._cache()
        return out

    @staticmethod
    def _derived(Vs, v_out) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        Ws = [F.softplus(V) for V in Vs]  # [K, out, in]
        w = F.softplus(v_out)  # [K, d]
        P = w.unsqueeze(1)
        for W in reversed(Ws):
            P = torch.bmm(P, W)  # the path sum w^T W_L ... W_1 per replica, [K, 1, 1] at the end
        return Ws, w, P

    @classmethod
    def _monotone(cls, r: torch.Tensor, Vs, bs, v_out, s: float, cache: WeightCache) -> torch.Tensor:
        """MonotoneMLP1D.forward per replica: r [K, M] -> [K, M]."""
        Ws, w, P = cache.get((*Vs, v_out), lambda: cls._derived(Vs, v_out))
        h = (r / s).unsqueeze(-1)
        for W, b in zip(Ws, bs, strict=True):
            h = tanh(torch.baddbmm(b.unsqueeze(1), h, W.transpose(1, 2)))
        return s * torch.bmm(h, w.unsqueeze(-1)).squeeze(-1) / P.reshape(-1, 1)

    def forward(self, error: torch.Tensor, error_integral: torch.Tensor) -> torch.Tensor:
        lead = error.shape[:-1]
        e, sig = blocks(error, self.k), blocks(error_integral, self.k)
        lam = self.lam if self._lam_mix is None else _ratio(self.lam, self._lam_mix, self.lam_lo,
                                                            self.lam_span).unsqueeze(1)  # [K, 1, 2]
        r = e + lam * sig
        m = torch.sigmoid(self._mix).unsqueeze(1)
        n = torch.stack([self._monotone(r[..., c], *self._channels[c], self._weights[c]) for c in range(2)], -1)
        out = self._b.unsqueeze(1) + self.h_lo * r + self.h_span * m * n
        return out.reshape(*lead, 2)


ConstrainedPegMean.stacked = StackedConstrainedMean


def build(cfg) -> ConstrainedPegMean:
    c = cfg.algo.constraint
    return ConstrainedPegMean(certified_set(cfg.env, c), hidden=(cfg.net.actor,) * cfg.net.depth,
                              in_scale=tuple(c.in_scale), init_std=c.init_std, bias=tuple(c.bias), alpha0=c.alpha0)
