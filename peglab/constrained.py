"""C-PPO's constrained actor mean (design §6.1, §6.3): slope bounds that hold for every input, by construction.

Per channel c: r_c = e_c + lam_c sigma_c and u_c = b_c + h_lo r_c + (h_hi - h_lo) m_c N_c(r_c), where N_c is a
monotone MLP with 0 < N_c' <= 1 everywhere (non-negative weights, tanh, output divided by the path sum) and
m_c = sigmoid(mix_c) in (0, 1). Hence du_c/de_c in [h_lo, h_hi], du_c/dsigma_c = lam_c du_c/de_c, and the cross
terms are exactly zero, whatever the parameters: PPO's updates can never leave the certified set.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from peglab.activations import tanh
from peglab.stability.bounds import CertifiedBounds


class MonotoneMLP1D(nn.Module):
    """N: R -> R with 0 < N'(r) <= 1 for all r (design §6.3)."""

    def __init__(self, hidden: tuple[int, ...], in_scale: float = 1.0, init_std: float = 0.5):
        super().__init__()
        dims = (1, *hidden)
        shapes = zip(dims[1:], dims[:-1], strict=True)
        self.V = nn.ParameterList([nn.Parameter(torch.randn(o, i) * init_std) for o, i in shapes])
        self.b = nn.ParameterList([nn.Parameter(torch.zeros(o)) for o in dims[1:]])  # zero bias: N'(0) = 1
        self.v_out = nn.Parameter(torch.randn(dims[-1]) * init_std)
        self.s = float(in_scale)  # input scale; the slope bound does not depend on it

    def forward(self, r: torch.Tensor) -> torch.Tensor:
        Ws = [F.softplus(V) for V in self.V]
        w = F.softplus(self.v_out)
        P = w
        for W in reversed(Ws):
            P = P @ W  # the path sum w^T W_L ... W_1, shape (1,)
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

    def forward(self, error: torch.Tensor, error_integral: torch.Tensor) -> torch.Tensor:
        r = error + self.lam * error_integral
        m = torch.sigmoid(self.mix)
        n = torch.stack([self.N[0](r[..., 0]), self.N[1](r[..., 1])], -1)
        return self.b + self.h_lo * r + self.h_span * m * n


class PIController(nn.Module):
    """u_c = bias_c + kp_c e_c + ki_c sigma_c: the classical baseline, as a policy mean with no parameters."""

    def __init__(self, kp, ki, bias):
        """Gains as [2] (one controller) or [N, 2] (one per trajectory of a batch)."""
        super().__init__()
        for name, v in (("kp", kp), ("ki", ki), ("bias", bias)):
            self.register_buffer(name, torch.as_tensor(v, dtype=torch.float32).clone())

    def forward(self, error: torch.Tensor, error_integral: torch.Tensor) -> torch.Tensor:
        return self.bias + self.kp * error + self.ki * error_integral
