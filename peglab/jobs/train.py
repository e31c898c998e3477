"""Job `cell`: train one cell with PPO, evaluating at the scale's marks and checkpointing so that it resumes exactly.

    config -> PegEnv -> actor/critic -> Collector -> GAE on [envs, time] -> ppo_update -> cell files

Training is indexed by episodes (one `train_horizon`-step trajectory per env). At the scale's checkpoint marks the
cell saves everything needed to continue exactly (networks, optimiser, env state and generator, every RNG,
counters); rerunning the cell resumes from its latest checkpoint and cuts its tables back to it, so a resumed run
writes the same rows as one run straight through. An untrained algorithm (the PI baseline) is evaluated once.
"""

from __future__ import annotations

import dataclasses
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.collectors import Collector

from peglab import names
from peglab.config import RunConfig, to_dict
from peglab.env import PegEnv
from peglab.interrupts import CellInterrupted, StopRequests
from peglab.logs import LOG
from peglab.mirror import make_mirror
from peglab.policy import action_std, build_actor, build_critic, collection_policy
from peglab.ppo import finished_episodes, make_loss, ppo_update
from peglab.progress import Progress
from peglab.protocol import evaluate_policy, summarize
from peglab.store import CellFiles
from peglab.threads import CellThreads

CHECKPOINT_VERSION = 1


class TrainingHealthError(FloatingPointError):
    """Non-finite losses, parameters or actions: the cell stops as failed, saying where."""


@dataclass
class Counters:
    iteration: int = 0  # collected batches
    frames: int = 0  # environment steps, all envs together
    episodes: int = 0  # finished training trajectories


@dataclass
class CellEvent:
    """What a callback sees after each iteration (tests use it to interrupt a cell at a known point)."""

    counters: Counters
    checkpoint: Path | None


def _rng_state(device: torch.device) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def evaluate_only(cfg: RunConfig, files: CellFiles, device: torch.device, threads: CellThreads) -> dict[str, Any]:
    """A policy that is not trained (the PI baseline): evaluated and audited once, at mark 0."""
    files.clear_tables()
    actor = build_actor(cfg, device)
    files.curve.append(evaluate_policy(cfg, actor, device, 0, Counters(), files, threads.evaluate))
    return summarize(cfg, files)


def train_cell(cfg: RunConfig, files: CellFiles, device: torch.device, threads: CellThreads,
           callback: Callable[[CellEvent], None] | None, stop: StopRequests) -> dict[str, Any]:
    torch.manual_seed(cfg.seed)
    env = PegEnv(cfg.env, seed=cfg.seed, device=device)
    actor, critic = build_actor(cfg, device), build_critic(cfg, device)
    params = list(actor.parameters()) + list(critic.parameters())
    # foreach: the same numbers as the per-tensor loop, ~5% less per minibatch on CPU (benchmarks/)
    optim = torch.optim.Adam(params, lr=cfg.algo.lr, eps=cfg.algo.adam_eps, foreach=True)
    counters, running = Counters(), torch.zeros(cfg.env.num_envs, device=device)
    rng_state = None

    ckpt_path = files.latest_checkpoint()
    if ckpt_path is not None:
        state = files.load_checkpoint(ckpt_path)
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint {ckpt_path} has version {state.get('version')!r}, this peglab writes "
                             f"{CHECKPOINT_VERSION}; delete the cell folder to start over")
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        optim.load_state_dict(state["optim"])
        env.load_state_dict(state["env"])
        counters = Counters(**state["counters"])
        LOG.info(f"resuming from {ckpt_path.name} (episode {counters.episodes}, frames {counters.frames})")
        running = state["running_return"].to(device)
        rng_state = state["rng"]
        files.curve.keep(lambda r: int(r["iteration"]) <= counters.iteration)
        files.eval.keep(lambda r: int(r[names.EVAL_MARK]) <= counters.episodes)
        files.audit.keep(lambda r: int(r[names.EVAL_MARK]) <= counters.episodes)
    else:  # a fresh start: drop rows a run that died before its first checkpoint may have left
        files.clear_tables()

    # The collector probes its policy once when built; fork_rng keeps that probe off the training stream, so the
    # fused policy (policy.collection_policy) collects the very batches ProbabilisticActor would.
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        collector = Collector(env, collection_policy(actor, cfg), frames_per_batch=cfg.algo.frames_per_batch,
                              total_frames=-1, device=device, auto_register_policy_transforms=False,
                              track_traj_ids=False)  # nothing reads ("collector", "traj_ids"); ~15% of collection
    if rng_state is not None:  # restored last: nothing above may draw from the global generators
        _set_rng_state(rng_state, device)
    loss_module, gae = make_loss(cfg, actor, critic)
    loss_module.to(device)  # its coefficient buffers live with the networks
    mirror = make_mirror(cfg.logger, files.root, to_dict(cfg), None if ckpt_path is None else counters.frames)
    progress = Progress(cfg.progress, total=cfg.scale.episodes, initial=counters.episodes)
    ckpt_marks = [m for m in cfg.scale.checkpoint_marks if m > counters.episodes]
    eval_marks = [m for m in cfg.scale.eval_marks if m > counters.episodes]
    try:
        if counters.episodes < cfg.scale.episodes:
            for batch in collector:
                # ALGO LOGIC: a batch of num_envs x steps_per_env transitions, its advantages and value targets
                counters.iteration += 1
                counters.frames += batch.numel()
                with torch.no_grad():
                    gae(batch)
                where = f"at iteration {counters.iteration} (episodes {counters.episodes}, frames {counters.frames})"
                # ALGO LOGIC: the PPO update (peglab.ppo), guarded: a non-finite number stops the cell, saying where
                if not bool(torch.isfinite(batch["action"]).all()):
                    raise TrainingHealthError(f"non-finite actions in the collected batch {where}")
                try:
                    stats = ppo_update(batch.reshape(-1), loss_module, optim, params, cfg)
                except FloatingPointError as exc:
                    raise TrainingHealthError(f"{exc} {where}") from exc
                bad = [n for n, prm in (*actor.named_parameters(), *critic.named_parameters())
                       if not bool(torch.isfinite(prm).all())]
                if bad:
                    raise TrainingHealthError(f"non-finite parameters {bad} after the PPO update {where}")
                # PLUMBING: the curve's rows, the evaluation protocol at its marks, checkpoints, progress, stopping
                stats[names.ACTION_STD] = action_std(actor)
                returns = finished_episodes(batch["next", "reward"].squeeze(-1), batch["next", "done"].squeeze(-1),
                                            running)
                rows = [(counters.iteration, counters.frames, counters.episodes + i + 1, names.TRAIN_RETURN, r)
                        for i, r in enumerate(returns)]
                counters.episodes += len(returns)
                rows += [(counters.iteration, counters.frames, counters.episodes, k, v) for k, v in stats.items()]
                while eval_marks and eval_marks[0] <= counters.episodes:
                    rows += evaluate_policy(cfg, actor, device, eval_marks.pop(0), counters, files, threads.evaluate)
                files.curve.append(rows)
                mirror.log(rows)
                saved = None
                finished = counters.episodes >= cfg.scale.episodes
                at_mark = bool(ckpt_marks) and ckpt_marks[0] <= counters.episodes
                if at_mark or finished or stop.requested:
                    while ckpt_marks and ckpt_marks[0] <= counters.episodes:
                        ckpt_marks.pop(0)
                    saved = files.save_checkpoint(counters.episodes, counters.iteration, {
                        "version": CHECKPOINT_VERSION, "actor": actor.state_dict(), "critic": critic.state_dict(),
                        "optim": optim.state_dict(), "env": env.state_dict(),
                        "counters": dataclasses.asdict(counters), "running_return": running.cpu(),
                        "rng": _rng_state(device)})
                progress.update(counters.episodes, counters.frames, returns)
                if stop.requested and not finished:
                    raise CellInterrupted(stop.signum, f"interrupted by {signal.Signals(stop.signum).name} {where}; "
                                                       f"checkpoint {saved.name} written: rerun to resume")
                if callback is not None:
                    callback(CellEvent(counters=counters, checkpoint=saved))
                if finished:
                    break
    finally:
        progress.close()
        mirror.close()
        collector.shutdown()
    return summarize(cfg, files)
