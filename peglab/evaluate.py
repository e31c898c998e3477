"""Batched deterministic evaluation rollout (SPEC §4): N trajectories x H steps as one `PegSim` of batch N.

Only what the metrics need is kept (running sums, never the whole trajectory), so 8000 x 8000 fits in a few
hundred MB. The policy is any module mapping the policy's input tensors to the mean action.
"""

from __future__ import annotations

import torch
from torch import nn

from peglab.config import EnvConfig
from peglab.names import (
    FINAL_E_F,
    FINAL_E_X,
    FINAL_ERROR,
    GOAL_NAMES,
    INIT_NAMES,
    PARAM_NAMES,
    RETURN,
    RETURN_TRAIN_HORIZON,
)
from peglab.sim import PegSim


@torch.inference_mode()
def rollout(policy: nn.Module, cfg: EnvConfig, *, n: int, horizon: int, seed: int, distribution: str,
            integral_input: bool, final_window: int = 5, device: torch.device | str = "cpu",
            trajectories: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """Run `policy` deterministically on n fresh trajectories (or the given ones) for `horizon` steps.

    Returns per-trajectory metrics and the trajectories' parameters, goals and initial states.
    """
    if horizon < final_window:
        raise ValueError(f"horizon={horizon} is shorter than the final-error window final_window={final_window}")
    sim = PegSim(cfg, n, seed=seed, distribution=distribution, device=device, trajectories=trajectories)
    zeros = torch.zeros(n, device=sim.device)
    ret, ret_train, err_sum, ex_sum, ef_sum = (zeros.clone() for _ in range(5))
    train_h = min(cfg.train_horizon, horizon)
    window_start = horizon - final_window + 1  # errors e_k for k in [H - window + 1, H]
    for k in range(horizon):
        s = sim.state
        inputs = (s.error, s.error_integral) if integral_input else (s.error,)
        reward = sim.step(policy(*inputs))
        ret += reward
        if k < train_h:
            ret_train += reward
        if k + 1 >= window_start:
            e = sim.state.error
            err_sum += torch.linalg.vector_norm(e, dim=-1)
            ex_sum += e[:, 0].abs()
            ef_sum += e[:, 1].abs()
    out = {FINAL_ERROR: err_sum / final_window, FINAL_E_X: ex_sum / final_window,
           FINAL_E_F: ef_sum / final_window, RETURN_TRAIN_HORIZON: ret_train, RETURN: ret}
    out.update({k: sim.traj[k] for k in (*PARAM_NAMES, *GOAL_NAMES, *INIT_NAMES)})
    return out
