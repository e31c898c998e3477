"""The goal as the closed loop's equilibrium: its state, and the integral state at which a policy that reads the
integral of the error commands the goal's input (pi(0, sigma) = u*, damped Newton on sigma), with the policy's
Jacobian by autograd."""

from __future__ import annotations

import torch
from torch.func import jacrev, vmap


def policy_jacobian(fn, S: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
    """dpi/ds [N, actions, inputs] of the mean action at states S [N, inputs] (the peg's: [N, 2, 4])."""
    jac = vmap(jacrev(lambda s: fn(s.unsqueeze(0)).squeeze(0)))
    return torch.cat([jac(part) for part in S.split(chunk)]) if len(S) else S.new_zeros(0, 2, 4)


def _sigma_jacobian(fn, sigma: torch.Tensor) -> torch.Tensor:
    """dpi/dsigma [n, actions, channels] of pi(0, sigma) by one backward pass per output of the batch (rows are
    independent; as ClosedLoop.jacobian)."""
    with torch.enable_grad():
        s = sigma.detach().requires_grad_(True)
        u = fn(torch.cat([torch.zeros_like(s), s], -1))
        a = u.shape[1]
        rows = [torch.autograd.grad(u[:, i].sum(), s, retain_graph=i < a - 1)[0] for i in range(a)]
    return torch.stack(rows, -2)


def start_grid(channels: int, dtype: torch.dtype, device: torch.device | str, budget: int = 4096) -> torch.Tensor:
    """Integral states to start the goal's solve from where sigma = 0 fails [G, channels]: per channel 0 and +- up
    to 19 magnitudes evenly spaced on a log scale from 1e-3 to 1e3 (19: 10^(k/3); the integral's scale is the
    policy's to choose and differs by channel), the product over channels, at most `budget` points (fewer
    magnitudes with more channels)."""
    per = max(1, min(19, int((budget ** (1 / channels) - 1) / 2)))
    mags = torch.logspace(-3, 3, per, dtype=dtype, device=device)
    values = torch.cat([mags.new_zeros(1), mags, -mags])
    return torch.cartesian_prod(*[values] * channels).reshape(-1, channels)


def _damped_newton(fn, sigma: torch.Tensor, u_star: torch.Tensor, iters: int, tol: float, halvings: int
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Damped Newton for pi(0, sigma) = u* from `sigma` (each row its own start); returns (sigma, residual)."""
    n, actions = u_star.shape
    channels = sigma.shape[-1]
    sigma = sigma.clone()

    def residual(sig, target):
        return fn(torch.cat([torch.zeros_like(sig), sig], -1)) - target

    R = residual(sigma, u_star)
    active = torch.nonzero(R.norm(dim=-1) > tol).squeeze(-1)
    for _ in range(iters):
        if active.numel() == 0:
            break
        sa, Ra, ua = sigma[active], R[active], u_star[active]
        Js = _sigma_jacobian(fn, sa).to(torch.float64)
        step = -(torch.linalg.pinv(Js) @ Ra.to(torch.float64).unsqueeze(-1)).squeeze(-1).to(sa.dtype)
        scales = 0.5 ** torch.arange(halvings, dtype=sa.dtype, device=sa.device)  # [H]
        cand = sa.unsqueeze(0) + scales[:, None, None] * step.unsqueeze(0)  # [H, n, channels]
        Rc = residual(cand.reshape(-1, channels), ua.repeat(halvings, 1)).reshape(halvings, -1, actions)
        best = Rc.norm(dim=-1).argmin(0)
        pick = torch.arange(len(active), device=sa.device)
        improved = Rc[best, pick].norm(dim=-1) < Ra.norm(dim=-1)
        sa[improved], Ra[improved] = cand[best, pick][improved], Rc[best, pick][improved]
        sigma[active], R[active] = sa, Ra
        active = active[improved & (Ra.norm(dim=-1) > tol)]
    return sigma, R.norm(dim=-1)


def _grid_starts(fn, grid: torch.Tensor, u_star: torch.Tensor, starts: int, chunk: int = 1024) -> torch.Tensor:
    """For each row of u_star, the indices [n, starts] of the grid points whose Newton step to it is shortest
    (pinv(dpi/dsigma) (u* - pi(0, sigma)) at each point, one batch: pi(0, sigma) does not depend on the row); a
    point whose linear model cannot reach u* (dpi/dsigma singular there, as on a tanh network's flat part or at a
    maximum) ranks last. Shortest step rather than nearest output: a flat part's outputs can lie near u* with no
    root there."""
    out = fn(torch.cat([torch.zeros_like(grid), grid], -1))  # [G, actions]
    J = _sigma_jacobian(fn, grid).to(torch.float64)  # [G, actions, channels]
    P = torch.linalg.pinv(J)  # [G, channels, actions]
    k = min(starts, len(grid))
    picks = []
    for part in u_star.split(chunk):
        gap = (part[:, None] - out[None]).to(torch.float64)  # [m, G, actions]
        step = torch.einsum("gca,mga->mgc", P, gap)
        unreached = (torch.einsum("gac,mgc->mga", J, step) - gap).norm(dim=-1) > 1e-6 * gap.norm(dim=-1).clamp_min(1)
        score = torch.where(unreached, torch.full_like(step[..., 0], float("inf")), step.norm(dim=-1))
        picks.append(score.topk(k, largest=False).indices)
    return torch.cat(picks)


def solve_goal_equilibrium(fn, u_star: torch.Tensor, channels: int, iters: int, tol: float, halvings: int = 8,
                           starts: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Damped Newton for pi(0, sigma) = u* per row; returns (sigma*, converged).

    Each iteration takes the Newton step (pseudo-inverse of dpi/dsigma) scaled by the one of 1, 1/2, ...,
    1/2^(halvings-1) whose residual is smallest (the first that lowers it at all overshot: a full step from sigma = 0
    can land far out on a tanh network's flat part, a little lower than where it started, and stall there); a row
    whose residual no scale lowers leaves the iteration. The first start is sigma = 0; a row it misses starts again
    from the `starts` points of `start_grid` with the shortest Newton step to its u* (`_grid_starts`), in that
    order, until one converges: from sigma = 0 a policy's map can offer no descent that reaches the root its
    rollouts settle at.
    """
    n = len(u_star)
    sigma, r = _damped_newton(fn, u_star.new_zeros(n, channels), u_star, iters, tol, halvings)
    ok = r <= tol
    missed = torch.nonzero(~ok).squeeze(-1)
    if missed.numel() and starts > 0:
        grid = start_grid(channels, u_star.dtype, u_star.device)
        order = _grid_starts(fn, grid, u_star[missed], starts)  # [m, starts], the shortest step first
        for k in range(order.shape[1]):
            left = ~ok[missed]
            if not left.any():
                break
            rows = missed[left]
            s_k, r_k = _damped_newton(fn, grid[order[left, k]], u_star[rows], iters, tol, halvings)
            hit = r_k <= tol
            sigma[rows[hit]], ok[rows[hit]] = s_k[hit], True
    return sigma, ok
