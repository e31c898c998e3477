"""Batched deterministic evaluation rollout (docs/protocol.md): N trajectories x H steps as one `PegSim` of batch N.

Only what the metrics need is kept (running sums and, to classify failures, the last `tail_window` steps of the
error in a ring buffer; never the whole trajectory), so 8000 x 8000 fits in a few hundred MB. The policy is any
module mapping the policy's input tensors to the mean action.
"""

from __future__ import annotations

import time

import torch
from torch import nn

from peglab.compiling import Trusted, maybe_compile
from peglab.config import EnvConfig
from peglab.failures import TailRecorder, classify_tails
from peglab.frozen import frozen_weights
from peglab.logs import LOG
from peglab.names import (
    FAILURE_CLASS,
    FINAL_E_F,
    FINAL_E_X,
    FINAL_ERROR,
    FINAL_X,
    FINAL_Z,
    GOAL_NAMES,
    INIT_NAMES,
    PARAM_NAMES,
    RETURN,
    RETURN_TRAIN_HORIZON,
)
from peglab.sim import PegSim, Plant, SimState, advance, sample_trajectories

PROGRESS_EVERY_S = 10.0  # a rollout longer than this says how far it got, about this often


class _Progress:
    """Log lines while a rollout runs: its step, the seconds it took so far and those left at that pace."""

    def __init__(self, horizon: int, n: int):
        self.horizon, self.n = horizon, n
        self.t0 = self.last = time.monotonic()

    def step(self, k: int) -> None:
        now = time.monotonic()
        if now - self.last >= PROGRESS_EVERY_S:
            self.last = now
            left = (now - self.t0) * (self.horizon - k) / k
            LOG.info(f"rollout of {self.n} trajectories: step {k:,} of {self.horizon:,} "
                     f"({100 * k / self.horizon:.0f}%), {now - self.t0:.0f} s so far, ~{left:.0f} s left")


def _tick(policy: nn.Module, integral_input: bool, state: SimState, traj: dict[str, torch.Tensor], plant: Plant
          ) -> tuple[SimState, torch.Tensor]:
    """One step of the rollout: the policy's command from the state, then the physics (peglab.sim.advance)."""
    inputs = (state.error, state.error_integral) if integral_input else (state.error,)
    return advance(state, traj, policy(*inputs), plant)


@torch.inference_mode()
def rollout(policy: nn.Module, cfg: EnvConfig, *, n: int, horizon: int, seed: int, distribution: str,
            integral_input: bool, final_window: int = 5, device: torch.device | str = "cpu",
            trajectories: dict[str, torch.Tensor] | None = None, tail_window: int = 0,
            replicas: int = 1, compile: bool = False) -> dict[str, torch.Tensor]:
    """Run `policy` deterministically on n fresh trajectories (or the given ones) for `horizon` steps.

    Returns per-trajectory metrics and the trajectories' parameters, goals and initial states; with
    `tail_window` > 0 also FAILURE_CLASS, the index in peglab.failures.CLASSES of each trajectory's final
    `tail_window` steps. `replicas` K > 1: `policy` is a replicate group's (peglab.replicas) and all K policies
    run on the same n trajectories in one batch of K n (seed k's block k); every output is [K n]. `compile`: each
    step's policy and physics run as one compiled function (peglab.compiling), the same numbers in another float
    order.
    """
    if horizon < final_window:
        raise ValueError(f"horizon={horizon} is shorter than the final-error window final_window={final_window}")
    if replicas > 1:  # the very draws PegSim(seed) makes, repeated once per policy
        if trajectories is None:
            gen = torch.Generator(device=device).manual_seed(seed)
            trajectories = sample_trajectories(cfg, n, gen, distribution, torch.device(device))
        trajectories = {k: v.repeat(replicas) for k, v in trajectories.items()}
        n = n * replicas
    sim = PegSim(cfg, n, seed=seed, distribution=distribution, device=device, trajectories=trajectories)
    zeros = torch.zeros(n, device=sim.device)
    ret, ret_train, err_sum, ex_sum, ef_sum = (zeros.clone() for _ in range(5))
    train_h = min(cfg.train_horizon, horizon)
    window_start = horizon - final_window + 1  # errors e_k for k in [H - window + 1, H]
    tail_window = min(tail_window, horizon)
    tail = TailRecorder(n, tail_window, sim.device) if tail_window else None
    tick = Trusted(maybe_compile(_tick, "rollout", compile), 2, compile, name="rollout")  # trusted after 2 steps
    plant = sim.plant
    with frozen_weights():  # the policy is fixed for the whole rollout: it may keep what it derives (peglab.frozen)
        progress = _Progress(horizon, n)
        for k in range(horizon):
            sim.state, reward = tick(policy, integral_input, sim.state, sim.traj, plant)
            progress.step(k + 1)
            ret += reward
            if k < train_h:
                ret_train += reward
            if tail is not None and k + 1 > horizon - tail_window:
                tail.push(sim.state.error)
            if k + 1 >= window_start:
                e = sim.state.error
                err_sum += torch.linalg.vector_norm(e, dim=-1)
                ex_sum += e[:, 0].abs()
                ef_sum += e[:, 1].abs()
    out = {FINAL_ERROR: err_sum / final_window, FINAL_E_X: ex_sum / final_window,
           FINAL_E_F: ef_sum / final_window, RETURN_TRAIN_HORIZON: ret_train, RETURN: ret,
           FINAL_X: sim.state.x, FINAL_Z: sim.state.z}
    out.update({k: sim.traj[k] for k in (*PARAM_NAMES, *GOAL_NAMES, *INIT_NAMES)})
    if tail is not None:
        out[FAILURE_CLASS] = classify_tails(tail.tail())
    return out
