"""The closed loop's own equilibrium near the goal: where a trajectory settles, the error it keeps there, and
whether it can settle there at all.

Any task's: the loop state is xi = (y, sigma_k-1), y the plant's state as its simulator gives it (the peg's (x, z),
the motor's (theta, omega, torque); peglab.envs.batched.BatchedSim's loop functions), for a policy that reads the
integral of the error, and xi = y for one that does not (its integral state feeds nothing back, and sigma_k =
sigma_k-1 + dt e_k has no fixed point unless e = 0). The closed-loop map F is `jacobian.closed_loop_step` (the
policy composed with the task's `advance`, clip and contact included), so the solver needs no derivation for the
task: it solves F(xi) = xi by damped Newton with the Jacobian by autograd (`loop.py`), in float64 (a float32 network
cannot resolve a residual below ~1e-6 of its output, and a missed equilibrium is a predicted failure).

Starting points are the audit's own, never the rollout's: the goal itself (e = 0, the integral state where the
policy commands the goal's input, `goal.solve_goal_equilibrium`) and, for what that misses, the state the
command at the goal's error holds (the peg's: the position it commands; a task where a constant command holds no
state has no second start). The equilibrium is stable when the spectral radius of dF/dxi is <= 1 +
rho_tol; otherwise it oscillates (the leading eigenvalue negative or complex) or drifts (real and > 1). An
equilibrium that flips (its leading eigenvalue real and < -1) may hand the loop to a stable period-2 cycle, which
contact loss and the clip bound: the `cycle` kind, found by the same Newton on F(F(xi)) = xi. The predicted final
error is ||e|| at a stable equilibrium (or where a wound-up integral has brought the loop by the test's end:
`_wound_up`), the mean of ||e|| over a cycle, in the units the rollouts are thresholded in, and infinite where the
loop neither settles nor cycles, or no equilibrium is found (a predicted failure at every threshold).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from peglab.envs import TaskConfig, task
from peglab.learning.frozen import frozen_weights
from peglab.stability.goal import solve_goal_equilibrium
from peglab.stability.jacobian import spectral_radius
from peglab.stability.loop import ClosedLoop, TwoSteps, as_float64, newton, plant_of

STABLE, WINDUP, CYCLE, OSCILLATING, DRIFTING, NONE = "stable", "windup", "cycle", "oscillating", "drifting", "none"
KINDS = (STABLE, WINDUP, CYCLE, OSCILLATING, DRIFTING, NONE)  # the index of each is what `Equilibrium.kind` holds
SETTLES = (STABLE, WINDUP, CYCLE)  # the kinds whose error is the predicted final error
CYCLE_STARTS = (0.02, 0.1, 0.4)  # how far from an unstable equilibrium, along its flip eigenvector, the search for
# a period-2 cycle starts (state units: m for the positions); the first that converges away from the equilibrium
SLOW_FLOW_STEPS = 20  # steps of the exponential Euler rule over a test for a wound-up integral (`_wound_up`)
FLAT_FLOW = 1e-5  # a row leaves the flow when ||d e*/d sigma|| times the time left is below this: its error is final


@dataclass
class Equilibrium:
    """Per trajectory [N]: the loop state found (xi [N, d]), whether Newton converged, the error there (e [N, 2]
    and its norm), the spectral radius of the closed loop's Jacobian there, its kind (index in KINDS) and the
    predicted final error (||e|| where stable or wound up; for a period-2 cycle the mean of ||e|| over its two
    states, a final window of odd length w lying between ((w+1) a + (w-1) b) / 2w and the same with a, b swapped;
    inf otherwise)."""

    state: torch.Tensor
    found: torch.Tensor
    e: torch.Tensor
    error: torch.Tensor
    rho: torch.Tensor
    kind: torch.Tensor
    predicted_error: torch.Tensor
    cycle: torch.Tensor  # [N, 2]: ||e|| at the two states of a period-2 cycle (NaN where the kind is not `cycle`)

    def kinds(self) -> list[str]:
        return [KINDS[i] for i in self.kind.tolist()]


def _period_two(sim: type, p64: nn.Module, integral_input: bool, t: dict[str, torch.Tensor], plant,
                xi: torch.Tensor, J: torch.Tensor, iters: int, tol: float, rho_tol: float
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """For equilibria xi [n, d] whose leading eigenvalue (of J [n, d, d]) is real and negative (a flip): the
    stable period-2 cycle the loop settles onto, searched by Newton on F(F(xi)) = xi from xi + delta v (v the flip
    eigenvector, delta in CYCLE_STARTS). Returns (found [n], ||e|| at the cycle's two states [n, 2])."""
    n = len(xi)
    vals, vecs = torch.linalg.eig(J)
    lead = vals.abs().argmax(-1)
    v = vecs.gather(-1, lead[:, None, None].expand(n, J.shape[-1], 1)).squeeze(-1).real
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    found = torch.zeros(n, dtype=torch.bool, device=xi.device)
    errors = torch.full((n, 2), float("nan"), dtype=xi.dtype, device=xi.device)
    for delta in CYCLE_STARTS:
        todo = torch.nonzero(~found).squeeze(-1)
        if todo.numel() == 0:
            break
        t_todo = {k: w[todo] for k, w in t.items()}
        sub = TwoSteps(sim, p64, integral_input, t_todo, plant)
        c, ok = newton(sub, xi[todo] + delta * v[todo], iters, tol)
        r = torch.arange(len(todo), device=xi.device)
        c2 = ClosedLoop.step(sub, c, r)  # the cycle's other state (one step of F)
        away = ClosedLoop.scaled_residual(sub, c, c2, r).norm(dim=-1) > 1e3 * tol
        rho2, _ = spectral_radius(sub.jacobian(c, r))
        ok = ok & away & (rho2 <= 1 + rho_tol)
        e1 = sim.error_of(c[:, :sim.loop_dims], t_todo).norm(dim=-1)
        e2 = sim.error_of(c2[:, :sim.loop_dims], t_todo).norm(dim=-1)
        errors[todo[ok]] = torch.stack([e1, e2], -1)[ok]
        found[todo[ok]] = True
    return found, errors


def _slow_rate(sim: type, p64: nn.Module, t: dict[str, torch.Tensor], plant, y: torch.Tensor, sigma: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(A = d e* / d sigma [n, C, C], d y* / d sigma [n, d, C], dF/dy [n, d, d]) at a fast equilibrium y of the
    loop held at sigma: by the implicit function theorem d y* / d sigma = (I - dF/dy)^-1 dF/dsigma, and A = de/dy
    of that, each part by autograd."""
    n, d, c = len(y), y.shape[-1], sigma.shape[-1]
    m = d + c  # outputs: F's d, the error's c
    with torch.enable_grad():  # m copies of the batch, copy i's output i summed: one backward pass for all rows
        yy, ss = y.detach().repeat(m, 1).requires_grad_(True), sigma.detach().repeat(m, 1).requires_grad_(True)
        tm = {k: v.repeat(m) for k, v in t.items()}
        out = torch.cat([ClosedLoop(sim, p64, True, tm, plant, hold=ss).step(yy, torch.arange(m * n, device=y.device)),
                         sim.error_of(yy, tm)], -1)
        g_y, g_s = torch.autograd.grad(out.view(m, n, m).diagonal(dim1=0, dim2=2).sum(), (yy, ss))
    g_y, g_s = g_y.view(m, n, d).transpose(0, 1), g_s.view(m, n, c).transpose(0, 1)  # [n, output, input]
    J_y, J_s, E_y = g_y[:, :d], g_s[:, :d], g_y[:, d:]
    dy = torch.linalg.pinv(torch.eye(d, dtype=y.dtype, device=y.device) - J_y) @ J_s  # pinv: I - dF/dy may be
    # singular (a saturated incremental command), as in newton
    return E_y @ dy, dy, J_y


def _wound_up(sim: type, p64: nn.Module, t: dict[str, torch.Tensor], plant, starts: tuple[torch.Tensor, ...],
              channels: int, horizon: int, iters: int, tol: float
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The loop's state after `horizon` steps for rows with no equilibrium, on the slow flow of their integral.

    The fast part (x, z) settles within tens of steps at a held integral state sigma, while sigma_k = sigma_k-1 +
    dt e_k moves on its own time scale, so the loop follows d sigma / dt = e*(sigma), e* the error at the fast
    part's equilibrium at sigma, from the test's start (sigma = 0; its initial transient is left out). The flow is
    integrated by the exponential Euler rule in SLOW_FLOW_STEPS steps, exact where e* is affine in sigma and stable
    however fast a channel's integral settles (a PI's position channel does within a step of the rule). The fast
    equilibrium: from `starts` by Newton at the start (the first that converges), then along the way its tangent's
    prediction and one chord step (the Jacobians of the rate), and by Newton again at the end. A row whose e* can
    no longer move (||d e* / d sigma|| times the time left below FLAT_FLOW: its outputs saturated, the box-edge
    seeds) leaves the flow with its error final; one whose step leaves the finite numbers leaves it unconverged.
    Returns (y [n, d], sigma [n, channels] at the end, converged at the start and the end)."""
    n = len(starts[0])

    def fast(rows: torch.Tensor, sigma: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sub = {k: v[rows] for k, v in t.items()}
        y, ok = newton(ClosedLoop(sim, p64, True, sub, plant, hold=sigma), y, iters, tol)
        return y, ok & torch.isfinite(y).all(-1)

    everyone = torch.arange(n, device=starts[0].device)
    sigma = starts[0].new_zeros(n, channels)
    y, ok = fast(everyone, sigma, starts[0])
    for start in starts[1:]:  # a converged row stays where it is (its residual is already below tol)
        if not bool(ok.all()):
            y, ok_s = fast(everyone, sigma, torch.where(ok[:, None], y, start))
            ok |= ok_s
    h = horizon * plant.dt / SLOW_FLOW_STEPS
    eye_c = torch.eye(channels, dtype=sigma.dtype, device=sigma.device)
    eye_d = torch.eye(sim.loop_dims, dtype=sigma.dtype, device=sigma.device)
    flowing = ok.clone()
    for i in range(SLOW_FLOW_STEPS):
        live = torch.nonzero(flowing).squeeze(-1)
        if not live.numel():
            break
        sub = {k: v[live] for k, v in t.items()}
        y_l, s_l = y[live], sigma[live]
        A, dy, J_y = _slow_rate(sim, p64, sub, plant, y_l, s_l)
        left = (SLOW_FLOW_STEPS - i) * h
        flat = torch.linalg.matrix_norm(A, ord=2) * left <= FLAT_FLOW  # e* no longer moves: the row's flow is done
        if bool(flat.any()):
            e_l = sim.error_of(y_l, sub)
            sigma[live[flat]] = s_l[flat] + left * e_l[flat]
            flowing[live[flat]] = False
            keep = ~flat
            live, sub = live[keep], {k: v[keep] for k, v in sub.items()}
            y_l, s_l, A, dy, J_y = y_l[keep], s_l[keep], A[keep], dy[keep], J_y[keep]
            if not live.numel():
                break
        c = channels
        block = torch.cat([torch.cat([h * A, eye_c.expand(len(live), c, c)], -1), A.new_zeros(len(live), c, 2 * c)],
                          -2)
        phi = torch.linalg.matrix_exp(block)[:, :c, c:]  # phi_1(hA) = (hA)^-1 (exp(hA) - I), A singular or not
        s_n = s_l + h * (phi @ sim.error_of(y_l, sub).unsqueeze(-1)).squeeze(-1)
        y_p = y_l + (dy @ (s_n - s_l).unsqueeze(-1)).squeeze(-1)  # the tangent's prediction, then one chord step
        G = ClosedLoop(sim, p64, True, sub, plant, hold=s_n).step(y_p, torch.arange(len(live), device=y.device)) - y_p
        y_n = y_p - (torch.linalg.pinv(J_y - eye_d) @ G.unsqueeze(-1)).squeeze(-1)
        moved = torch.isfinite(s_n).all(-1) & torch.isfinite(y_n).all(-1)
        y[live[moved]], sigma[live[moved]] = y_n[moved], s_n[moved]
        ok[live[~moved]], flowing[live[~moved]] = False, False
    live = torch.nonzero(ok).squeeze(-1)
    if live.numel():  # the end point, to the full tolerance
        y[live], ok[live] = fast(live, sigma[live], y[live])
    return y, sigma, ok


def _kinds(found: torch.Tensor, rho: torch.Tensor, lead: torch.Tensor, rho_tol: float, settled: int
           ) -> torch.Tensor:
    """KINDS index per row: `settled` where found and rho <= 1 + rho_tol, oscillating / drifting where unstable."""
    unstable = found & (rho > 1 + rho_tol)
    drift = unstable & (lead.imag.abs() <= 1e-12) & (lead.real > 0)
    kind = torch.full(found.shape, settled, dtype=torch.long, device=found.device)
    kind[unstable & ~drift] = KINDS.index(OSCILLATING)
    kind[drift] = KINDS.index(DRIFTING)
    kind[~found] = KINDS.index(NONE)
    return kind


def solve_equilibrium(policy: nn.Module, env: TaskConfig, traj: dict[str, torch.Tensor], *, integral_input: bool,
                      iters: int = 50, tol: float = 1e-9, rho_tol: float = 1e-9, horizon: int | None = None
                      ) -> Equilibrium:
    """The closed loop's equilibrium near the goal for each trajectory of `traj` (parameters and goals, [N]
    tensors), with `policy` the mean action (any dtype: it is solved on a float64 copy).

    With the integral input, an equilibrium has e = 0 (sigma_k = sigma_k-1 + dt e_k); where none is found, the
    integral winds up and the loop's fast part follows it: the `windup` kind, its state and error where the
    integral has wound up to at the end of a test of `horizon` steps (None: env.test_horizon), `_wound_up`. Its
    error is the predicted one (the command saturates, a bounded network output or the clip box, and the error
    stops changing; or the test ends while it still falls)."""
    entry = task(env.name)
    sim, c = entry.simulator(), len(entry.channels)
    device = next(iter(traj.values())).device
    horizon = env.test_horizon if horizon is None else horizon
    p64 = as_float64(policy)
    t64 = {k: v.to(torch.float64) for k, v in traj.items()}
    plant = plant_of(env, torch.float64, device)
    n = len(next(iter(t64.values())))
    goal, goal_u = sim.goal(t64)
    rows = torch.arange(n, device=device)
    zeros = torch.zeros(n, c, dtype=torch.float64, device=device)
    # the copy's weights are fixed for the whole solve: a module may keep what it derives from them
    # (peglab.learning.frozen)
    with torch.no_grad(), frozen_weights():
        if integral_input:  # the first start: the goal, at the integral state where the policy commands it
            u_star = sim.clip(goal_u, plant)
            sigma, sigma_ok = solve_goal_equilibrium(lambda s: p64(s[..., :c], s[..., c:]), u_star, c, iters, tol)
            sigma_ok &= (u_star == goal_u).all(-1)  # a goal outside the command box is no equilibrium
            first = torch.cat([goal, sigma], -1)
        else:
            sigma, first = zeros, goal
        # the second start: where the command the policy gives at the goal's error (and that integral state) holds
        # the plant, for a task whose constant command holds a state (the peg's: the commanded position)
        u0 = sim.clip(p64(zeros, sigma) if integral_input else p64(zeros), plant)
        y0 = sim.commanded(u0, t64)
        second = None if y0 is None else torch.cat([y0, sigma], -1) if integral_input else y0
        loop = ClosedLoop(sim, p64, integral_input, t64, plant)
        xi, found = first.clone(), torch.zeros(n, dtype=torch.bool, device=device)
        # with the integral input an equilibrium has e = 0, so where no integral state commands the goal's input
        # there is none to find: those rows go straight to the wind-up below
        tried = torch.nonzero(sigma_ok).squeeze(-1) if integral_input else rows
        if tried.numel():
            sub = ClosedLoop(sim, p64, integral_input, {k: v[tried] for k, v in t64.items()}, plant)
            xi[tried], found[tried] = newton(sub, first[tried], iters, tol)
        todo = tried[~found[tried]]
        if todo.numel() and second is not None:  # what the goal's start misses, from the second
            sub = ClosedLoop(sim, p64, integral_input, {k: v[todo] for k, v in t64.items()}, plant)
            x_s, ok = newton(sub, second[todo], iters, tol)
            xi[todo[ok]], found[todo[ok]] = x_s[ok], True
        rho, lead = spectral_radius(loop.jacobian(xi, rows))
        kind = _kinds(found, rho, lead, rho_tol, KINDS.index(STABLE))
        todo = torch.nonzero(~found).squeeze(-1) if integral_input else todo[:0]
        if todo.numel():  # no equilibrium: the fast part where the integral has wound up to by the test's end
            sub = {k: v[todo] for k, v in t64.items()}
            d = sim.loop_dims
            y00 = sim.commanded(sim.clip(p64(zeros[todo], zeros[todo]), plant), sub)
            starts = (first[todo, :d],) if y00 is None else (first[todo, :d], y00)
            y, s_end, ok = _wound_up(sim, p64, sub, plant, starts, c, horizon, iters, tol)
            held = ClosedLoop(sim, p64, integral_input, sub, plant, hold=s_end)
            r2, l2 = spectral_radius(held.jacobian(y, torch.arange(len(todo), device=device)))
            xi[todo] = torch.cat([y, s_end], -1)
            rho[todo], kind[todo] = r2, _kinds(ok, r2, l2, rho_tol, KINDS.index(WINDUP))
        e = sim.error_of(xi[:, :sim.loop_dims], t64)
        error = e.norm(dim=-1)
        predicted = error.clone()
        cycle = torch.full((n, 2), float("nan"), dtype=torch.float64, device=device)
        flip = torch.nonzero(found & (kind == KINDS.index(OSCILLATING)) & (lead.imag.abs() <= 1e-12)).squeeze(-1)
        if flip.numel():  # a flip: the loop may settle onto a period-2 cycle whose error is the prediction
            ok, two = _period_two(sim, p64, integral_input, {k: v[flip] for k, v in t64.items()}, plant, xi[flip],
                                  loop.jacobian(xi[flip], flip), iters, tol, rho_tol)
            kind[flip[ok]], predicted[flip[ok]], cycle[flip[ok]] = KINDS.index(CYCLE), two[ok].mean(-1), two[ok]
    settles = torch.isin(kind, torch.tensor([KINDS.index(k) for k in SETTLES], device=device))
    predicted = torch.where(settles, predicted, torch.full_like(error, float("inf")))
    return Equilibrium(state=xi, found=found, e=e, error=error, rho=rho, kind=kind, predicted_error=predicted,
                       cycle=cycle)
