"""The deterministic policy's return taken apart (issue 33): what of it is the tracking error and what the penalty on
the change of command, in the transient and after it, and when each trajectory settles.

The reward is r_k = -(||e_k+1|| + w_du c(u_k - u_k-1)) (peglab.envs.peg.sim.advance), so over a horizon the return
is the sum of an error part and an action-change part; each is split at `transient_steps` (the first second by
default). A trajectory settles within a threshold at the first time after which ||e|| stays at or below it to the
horizon's end (inf where it ends above). `trace` keeps whole trajectories (positions, commands, errors) of a few
of them, for a figure. The rollout is `peglab.evaluation.rollout`'s step, eager: the same numbers as the evaluation's
first `horizon` steps.
"""

from __future__ import annotations

import torch
from torch import nn

from peglab.envs.peg import GOALS
from peglab.envs.peg.config import PegConfig
from peglab.envs.peg.sim import PegSim, advance
from peglab.learning.frozen import frozen_weights
from peglab.names import RETURN_PARTS, SETTLE_THRESHOLDS

PARTS = RETURN_PARTS  # the four parts of the return (<= 0)
SETTLE = SETTLE_THRESHOLDS  # the thresholds of the settling times
TRACE = ("x", "z", "u_x", "u_z", "e_x", "e_f")  # what `trace` keeps per step


@torch.inference_mode()
def decompose(policy: nn.Module, env: PegConfig, *, n: int, seed: int, distribution: str, integral_input: bool,
              horizon: int | None = None, transient_steps: int | None = None,
              trajectories: dict[str, torch.Tensor] | None = None, trace: list[int] | tuple[int, ...] = (),
              device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Roll `policy` (the mean action) out on n trajectories (drawn as the evaluation draws them from `seed`, or the
    given ones) for `horizon` steps (None: env.train_horizon, the episode the return is reported over).

    Returns [n] tensors: PARTS (float64), `return` (their sum, as the evaluation's `return_train_horizon`),
    `settle_0.2` / `settle_0.05` (seconds), the goals (x_d, f_d), and with `trace` [len(trace), horizon] tensors
    of TRACE for those trajectories (`trace_x`, ...)."""
    horizon = env.train_horizon if horizon is None else horizon
    transient = round(1.0 / env.dt) if transient_steps is None else transient_steps
    sim = PegSim(env, n, seed=seed, distribution=distribution, device=device, trajectories=trajectories)
    sums = {name: torch.zeros(n, dtype=torch.float64, device=sim.device) for name in PARTS}
    last_above = {thr: torch.full((n,), -1, dtype=torch.long, device=sim.device) for thr in SETTLE}
    rows = torch.as_tensor(list(trace), dtype=torch.long, device=sim.device)
    kept = {name: torch.zeros(len(rows), horizon, device=sim.device) for name in TRACE}
    total = torch.zeros(n, device=sim.device)  # summed as the rollout sums it (float32, step by step)
    with frozen_weights():
        for k in range(horizon):
            inputs = (sim.state.error, sim.state.error_integral) if integral_input else (sim.state.error,)
            u = policy(*inputs)
            sim.state, reward = advance(sim.state, sim.traj, u, sim.plant)  # the rollout's step (rollout._tick)
            total += reward
            err = torch.linalg.vector_norm(sim.state.error, dim=-1)
            du = -reward - err  # w_du c(u_k - u_k-1), as advance adds it
            phase = "transient" if k < transient else "steady"
            sums[f"error_{phase}"] -= err.double()
            sums[f"du_{phase}"] -= du.double()
            for thr, last in last_above.items():
                last[err > thr] = k
            if len(rows):
                s = sim.state
                for name, value in zip(TRACE, (s.x, s.z, u[:, 0], u[:, 1], s.error[:, 0], s.error[:, 1]),
                                       strict=True):
                    kept[name][:, k] = value[rows]
    out = dict(sums)
    out["return"] = total  # the parts' sum to float32 rounding
    for thr, last in last_above.items():
        settle = (last + 1).double() * env.dt
        out[f"settle_{thr}"] = torch.where(last == horizon - 1, torch.full_like(settle, float("inf")), settle)
    if len(rows):
        out.update({f"trace_{name}": value for name, value in kept.items()})
    out.update({name: sim.traj[name] for name in GOALS})
    return out
