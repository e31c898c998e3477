"""Where a certified policy's slopes sit against their bounds (issue 33, point 2): is C-PPO pressing on its
constraint, on the states it visits?

C-PPO's mean is u_c = b_c + H_c(e_c + lam_c sigma_c) per channel with h_lo <= H_c' <= h_hi (peglab.algos.cppo), so
its slope du_c / de_c is H_c' at the state. `visited_states` keeps every `every`-th state (e, sigma) of a rollout:
the deterministic policy's on test trajectories, or, with `noise_std`, the stochastic policy's as training collects
them (the mean plus Gaussian noise of the actor's std); `slope_activity` reads the slopes there by autograd and
counts those within `rtol` of a bound, per channel.
"""

from __future__ import annotations

import torch
from torch import nn

from peglab.envs.peg.config import PegConfig
from peglab.envs.peg.sim import PegSim, advance
from peglab.learning.frozen import frozen_weights
from peglab.stability.audit import as_state_fn
from peglab.stability.bounds import CertifiedBounds
from peglab.stability.goal import policy_jacobian

EVERY = 20  # keep one state in this many steps (40 ms): neighbours are alike
RTOL = 0.01  # a slope within 1% of a bound sits at it
CHANNELS = ("x", "f")


@torch.no_grad()  # not inference mode: slope_activity differentiates through these states (cppo_lam's learned lam
# has autograd save sigma, which an inference tensor cannot be)
def visited_states(policy: nn.Module, env: PegConfig, *, n: int, seed: int, distribution: str, integral_input: bool,
                   horizon: int | None = None, every: int = EVERY, noise_std: torch.Tensor | None = None,
                   device: torch.device | str = "cpu") -> torch.Tensor:
    """States [n * ceil(horizon / every), 4] = (e, sigma) the policy reads, every `every`-th step of n trajectories
    of `horizon` steps (None: env.train_horizon, a training episode) drawn from `seed`; `noise_std` [2]: the
    commands are the mean plus that Gaussian noise (the exploration training collects with), drawn from seed + 1."""
    horizon = env.train_horizon if horizon is None else horizon
    sim = PegSim(env, n, seed=seed, distribution=distribution, device=device)
    gen = torch.Generator(device=device).manual_seed(seed + 1)
    kept = []
    with frozen_weights():
        for k in range(horizon):
            e, sigma = sim.state.error, sim.state.error_integral
            if k % every == 0:
                kept.append(torch.cat([e, sigma], -1))
            u = policy(e, sigma) if integral_input else policy(e)
            if noise_std is not None:
                u = u + noise_std * torch.randn(u.shape, generator=gen, device=u.device)
            sim.state, _ = advance(sim.state, sim.traj, u, sim.plant)
    return torch.cat(kept)


def slope_activity(policy: nn.Module, states: torch.Tensor, bounds: CertifiedBounds, *, integral_input: bool,
                   rtol: float = RTOL) -> dict[str, float]:
    """Per channel c (x, f): `at_h_lo_c` / `at_h_hi_c`, the fractions of `states` whose slope du_c / de_c lies
    within rtol of h_lo / h_hi, and `slope_c`, its median; `states` [M, 4] = (e, sigma)."""
    jac = policy_jacobian(as_state_fn(policy, integral_input), states)  # [M, 2, 4]
    slopes = torch.diagonal(jac[..., :2], dim1=-2, dim2=-1).detach()  # [M, 2]; jacrev leaves it in the graph
    out = {}
    for c, name in enumerate(CHANNELS):
        p = slopes[:, c].double()
        out[f"at_h_lo_{name}"] = float((p <= bounds.h_lo[c] * (1 + rtol)).double().mean())
        out[f"at_h_hi_{name}"] = float((p >= bounds.h_hi[c] * (1 - rtol)).double().mean())
        out[f"slope_{name}"] = float(p.median())
    return out
