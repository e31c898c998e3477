"""Batched deterministic evaluation rollout (docs/protocol.md): N trajectories x H steps as one batch of the task's
simulator (peglab.envs).

Only what the metrics need is kept (running sums and, to classify failures, the last `tail_window` steps of the
error in a ring buffer; never the whole trajectory), so 8000 x 8000 fits in a few hundred MB. The policy is any
module mapping the policy's input tensors to the mean action.
"""

from __future__ import annotations

import time

import torch
from torch import nn

from peglab.envs import TaskConfig, task
from peglab.evaluation.failures import TailRecorder, classify_tails, thresholds_for
from peglab.learning.frozen import frozen_weights
from peglab.names import FAILURE_CLASS, FINAL_ERROR, RETURN, RETURN_TRAIN_HORIZON, final_error, final_output
from peglab.runtime.compiling import Trusted, maybe_compile
from peglab.runtime.logs import LOG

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


def _tick(policy: nn.Module, integral_input: bool, advance, state, traj: dict[str, torch.Tensor], plant):
    """One step of the rollout: the policy's command from the state, then the physics (the task's `advance`)."""
    inputs = (state.error, state.error_integral) if integral_input else (state.error,)
    return advance(state, traj, policy(*inputs), plant)


@torch.inference_mode()
def rollout(policy: nn.Module, cfg: TaskConfig, *, n: int, horizon: int, seed: int, distribution: str,
            integral_input: bool, final_window: int = 5, device: torch.device | str = "cpu",
            trajectories: dict[str, torch.Tensor] | None = None, tail_window: int = 0,
            replicas: int = 1, compile: bool = False) -> dict[str, torch.Tensor]:
    """Run `policy` deterministically on n fresh trajectories (or the given ones) for `horizon` steps.

    Returns per-trajectory metrics and the trajectories' parameters, goals and initial states; with
    `tail_window` > 0 also FAILURE_CLASS, the index in peglab.evaluation.failures.CLASSES of each trajectory's final
    `tail_window` steps. `replicas` K > 1: `policy` is a replicate group's (peglab.learning.replicas) and all K policies
    run on the same n trajectories in one batch of K n (seed k's block k); every output is [K n]. `compile`: each
    step's policy and physics run as one compiled function (peglab.runtime.compiling), the same numbers in another float
    order.
    """
    if horizon < final_window:
        raise ValueError(f"horizon={horizon} is shorter than the final-error window final_window={final_window}")
    t = task(cfg.name)
    sim_class = t.simulator()
    if replicas > 1:  # the very draws the simulator of `seed` makes, repeated once per policy
        if trajectories is None:
            gen = torch.Generator(device=device).manual_seed(seed)
            trajectories = sim_class.sample(cfg, n, gen, distribution, torch.device(device))
        trajectories = {k: v.repeat(replicas) for k, v in trajectories.items()}
        n = n * replicas
    sim = sim_class(cfg, n, seed=seed, distribution=distribution, device=device, trajectories=trajectories)
    zeros = torch.zeros(n, device=sim.device)
    ret, ret_train, err_sum = (zeros.clone() for _ in range(3))
    channel_sums = [zeros.clone() for _ in t.channels]
    train_h = min(cfg.train_horizon, horizon)
    window_start = horizon - final_window + 1  # errors e_k for k in [H - window + 1, H]
    tail_window = min(tail_window, horizon)
    tail = TailRecorder(n, tail_window, sim.device, len(t.channels)) if tail_window else None
    tick = Trusted(maybe_compile(_tick, "rollout", compile), 2, compile, name="rollout")  # trusted after 2 steps
    plant, advance = sim.plant, sim_class.advance
    # the policy is fixed for the whole rollout: it may keep what it derives (peglab.learning.frozen)
    with frozen_weights():
        progress = _Progress(horizon, n)
        for k in range(horizon):
            sim.state, reward = tick(policy, integral_input, advance, sim.state, sim.traj, plant)
            progress.step(k + 1)
            ret += reward
            if k < train_h:
                ret_train += reward
            if tail is not None and k + 1 > horizon - tail_window:
                tail.push(sim.state.error)
            if k + 1 >= window_start:
                e = sim.state.error
                err_sum += torch.linalg.vector_norm(e, dim=-1)
                for c, total in enumerate(channel_sums):
                    total += e[:, c].abs()
    out = {FINAL_ERROR: err_sum / final_window}
    out.update({final_error(c): total / final_window for c, total in zip(t.channels, channel_sums, strict=True)})
    out.update({RETURN_TRAIN_HORIZON: ret_train, RETURN: ret})
    ends = sim_class.outputs(sim.state)
    out.update({final_output(o): ends[:, i] for i, o in enumerate(t.outputs)})
    out.update({k: sim.traj[k] for k in t.columns()})
    if tail is not None:
        out[FAILURE_CLASS] = classify_tails(tail.tail(), thresholds_for(t))
    return out
