"""Job `cell`: train a replicate group (one or more seeds of a cell) with its algorithm's learner (PPO:
peglab.learning.ppo), evaluating at the scale's marks and checkpointing so that it resumes exactly.

    configs -> TaskEnv of K x num_envs -> stacked actor/critic -> Collector -> the learner's update (PPO: GAE on
            [K envs, time], then ppo_update per seed) -> each seed's cell files

Every seed of the group is an independent replicate (peglab.learning.replicas, peglab.learning.ppo): its own generators
(init, trajectories, exploration noise, minibatch order), advantage normalisation, gradient clip, Adam state, files and
checkpoints; a lone cell is a group of one. A seed whose numbers go non-finite is marked failed, saying where, and
the others go on.

Training is indexed by episodes (one `train_horizon`-step trajectory per env). At the scale's checkpoint marks the
cell saves everything needed to continue exactly (networks, optimiser, env state and generator, every RNG,
counters); rerunning the cell resumes from its latest checkpoint and cuts its tables back to it, so a resumed run
writes the same rows as one run straight through. An untrained algorithm (the PI baseline) is evaluated once.

Read top to bottom: `train_group`'s loop (collect, update, marks) first, then what it calls in that order
(`start_group`, `training_rows`, `save_checkpoints`); the update itself is peglab.learning.ppo's, read the same way.
"""

from __future__ import annotations

import dataclasses
import signal
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.collectors import Collector

from peglab import names
from peglab.algos.registry import learner_of
from peglab.cells.checkpoints import (
    CHECKPOINT_VERSION,
    Counters,
    common_checkpoint,
    fresh_or_resumed,
    solo_adam,
    stack_adam,
)
from peglab.cells.loggers import make_mirror
from peglab.cells.store import CellFiles
from peglab.config import RunConfig, to_dict
from peglab.envs.env import TaskEnv
from peglab.evaluation.protocol import curve_rows, evaluate_group, summarize
from peglab.jobs.health import Health
from peglab.learning.frozen import frozen_batches
from peglab.learning.policy import Group, action_std, build_group, collection_policy, gaussian_head
from peglab.runtime import speedups
from peglab.runtime.interrupts import CellInterrupted, StopRequests
from peglab.runtime.logs import LOG
from peglab.runtime.progress import Progress, start_line
from peglab.runtime.threads import CellThreads
from peglab.schema import budget


@dataclass
class CellEvent:
    """What a callback sees after each iteration (tests use it to interrupt a cell at a known point)."""

    counters: Counters
    checkpoint: Path | None  # the first live seed's checkpoint written at this iteration, if any
    group: Any = None  # the group's networks (peglab.learning.policy.Group), for tests that poison one seed


def train_group(cfgs: list[RunConfig], files: list[CellFiles], device: torch.device, threads: CellThreads,
                callback: Callable[[CellEvent], None] | None, stop: StopRequests,
                on_failed: Callable[[int, str], None], *, compiled: bool = False) -> list[dict[str, Any] | None]:
    """Train the seeds of `cfgs` (one config per seed, equal but for `seed`) as one group, from the latest
    checkpoint they all hold; `files[k]` is seed k's cell. A seed that goes non-finite is reported through
    `on_failed(k, message)` and dropped; `compiled`: the update and the evaluation rollout run compiled
    (peglab.runtime.compiling). Returns each seed's summary (None for a failed one)."""
    k, cfg, n_envs = len(cfgs), cfgs[0], cfgs[0].env.num_envs
    run = start_group(cfgs, files, device, compiled)
    c, health = run.counters, Health(k, on_failed)
    mirrors = [make_mirror(cf.logger, f.root, to_dict(cf), c.frames if run.resumed else None)
               for cf, f in zip(cfgs, files, strict=True)]
    ckpt_marks = [m for m in cfg.scale.checkpoint_marks if m > c.episodes]
    eval_marks = [m for m in cfg.scale.eval_marks if m > c.episodes]
    LOG.info(start_line(cfg, [cf.seed for cf in cfgs], str(device), c.episodes, compiled))
    if note := budget.describe(cfg):
        LOG.info(note)
    progress = Progress(cfg.progress, total=cfg.scale.episodes, initial=c.episodes,
                        frames_per_episode=cfg.env.train_horizon, eval_marks=eval_marks, seeds=k)
    try:
        for batch in frozen_batches(run.collector) if c.episodes < cfg.scale.episodes else ():
            # (each batch collected with the weights fixed: peglab.learning.frozen)
            # collect: K seeds x num_envs x steps_per_env transitions
            c.iteration += 1
            c.frames += batch.numel() // k
            where = f"at iteration {c.iteration} (episodes {c.episodes}, frames {c.frames})"
            batch = health.check_actions(batch, where)
            # update: the learner's, on each seed's own frames (PPO: GAE, then its minibatches, peglab.learning.ppo); a
            # non-finite number stops that seed
            stats = run.update(batch, run.group.generators)
            health.check_update(stats, run.params, where)
            stats[names.ACTION_STD] = action_std(run.group.actor)
            # marks: the curve's rows, the evaluation protocol, checkpoints
            rows, returns = training_rows(run, batch, stats, health.alive, n_envs)
            while eval_marks and eval_marks[0] <= c.episodes:
                mark = eval_marks.pop(0)
                live = [f if health.alive[i] else None for i, f in enumerate(files)]
                means = [gaussian_head(run.group.sync_solo(i)[0]).mean if health.alive[i] else None
                         for i in range(k)]
                with progress.evaluating():  # not training time: the throughput leaves it out, the ETA adds it
                    metrics = evaluate_group(cfg, gaussian_head(run.group.actor).mean, means, device, mark, live,
                                             threads, compile=compiled)
                for i in range(k):
                    if health.alive[i]:
                        rows[i] += curve_rows(metrics[i], c.iteration, c.frames, c.episodes)
            for i in range(k):
                if health.alive[i]:
                    files[i].curve.append(rows[i])
                    mirrors[i].log(rows[i])
            done_training = c.episodes >= cfg.scale.episodes
            saved = None
            if (ckpt_marks and ckpt_marks[0] <= c.episodes) or done_training or stop.requested:
                while ckpt_marks and ckpt_marks[0] <= c.episodes:
                    ckpt_marks.pop(0)
                saved = save_checkpoints(run, cfgs, files, health.alive)
            progress.update(c.episodes, c.frames, returns)
            if not any(health.alive):
                break
            if stop.requested and not done_training:
                written = saved.name if saved is not None else "none"
                raise CellInterrupted(stop.signum, f"interrupted by {signal.Signals(stop.signum).name} at iteration "
                                      f"{c.iteration} (episodes {c.episodes}, frames {c.frames}); checkpoint "
                                      f"{written} written: rerun to resume")  # after this batch's episodes
            if callback is not None:
                callback(CellEvent(counters=c, checkpoint=saved, group=run.group))
            if done_training:
                break
    finally:
        progress.close()
        for m in mirrors:
            m.close()
        run.collector.shutdown()
    return [summarize(cf, f) if health.alive[i] else None for i, (cf, f) in enumerate(zip(cfgs, files, strict=True))]


@dataclass
class GroupRun:
    """What a replicate group trains with, fresh or resumed from the latest checkpoint all its seeds hold."""

    group: Group
    env: TaskEnv
    params: list[torch.Tensor]
    collector: Collector
    update: Any  # the learner's update (peglab.algos.registry.Learner): `optim`, called with each batch
    counters: Counters
    running: torch.Tensor  # each env's return so far in its current episode, [K x num_envs]
    resumed: bool


def start_group(cfgs: list[RunConfig], files: list[CellFiles], device: torch.device, compiled: bool) -> GroupRun:
    """Build the group's networks, env, collector and its learner's update (optimiser, loss); resumed, every one of
    them is restored from the common checkpoint (`checkpoints.common_checkpoint`) and the tables are cut back to it."""
    k, cfg = len(cfgs), cfgs[0]
    checkpoint = common_checkpoint(files)
    states = [fresh_or_resumed(f, checkpoint) for f in files]
    resumed = checkpoint is not None
    group = build_group(cfgs, device, states if resumed else None)
    env = TaskEnv(cfg.env, seed=[c.seed for c in cfgs], device=device)
    params = group.params()
    learner = learner_of(cfg.algo.name)
    if learner is None:
        raise ValueError(f"algo={cfg.algo.name} has no learner: it is evaluated as built (evaluate_only)")
    counters, running = Counters(), torch.zeros(k * cfg.env.num_envs, device=device)
    if resumed:
        env.load_blocks([s["env"] for s in states])
        counters = Counters(**states[0]["counters"])
        running = torch.cat([s["running_return"] for s in states]).to(device)
        for g, s in zip(group.generators, states, strict=True):
            g.set_state(s["rng"]["noise"])
    # The collector probes its policy once when built: the generators are restored after, so the probe's draw is
    # not on any seed's stream.
    saved_rng = [g.get_state() for g in group.generators]
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        collector = Collector(env, collection_policy(group.actor, cfg, group.generators),
                              frames_per_batch=cfg.algo.frames_per_batch * k, total_frames=-1, device=device,
                              auto_register_policy_transforms=False,
                              # ("collector", "traj_ids"): unread, and costly to number each step
                              track_traj_ids=not speedups.on("untracked_trajectories"))
    for g, st in zip(group.generators, saved_rng, strict=True):
        g.set_state(st)
    update = learner.build_update(cfg, group, device, compiled)  # its optimiser, loss and update step
    if resumed:
        update.optim.load_state_dict(stack_adam([s["optim"] for s in states]))
        for g in update.optim.param_groups:  # the loaded groups carry the saved run's Adam kernel: this run's
            g["fused"], g["foreach"] = speedups.on("fused_adam") or None, None  # switch decides (fused_adam)
    return GroupRun(group, env, params, collector, update, counters, running, resumed)


def training_rows(run: GroupRun, batch, stats: dict[str, list[float]], alive: list[bool], n_envs: int
                  ) -> tuple[list[list[tuple]], list[float]]:
    """This iteration's curve rows per seed (each finished episode's return, the batch's mean and spread of them,
    then the update's diagnostics, at the episodes now reached) and the live seeds' finished returns; advances the
    episode counter."""
    k, c = len(alive), run.counters
    rows: list[list[tuple]] = [[] for _ in range(k)]
    batch_returns: list[list[float]] = [[] for _ in range(k)]
    all_returns: list[float] = []
    reward, done = batch["next", "reward"].squeeze(-1), batch["next", "done"].squeeze(-1)
    finished = 0
    for i in range(k):
        block = slice(i * n_envs, (i + 1) * n_envs)
        returns = finished_episodes(reward[block], done[block], run.running[block])
        finished = len(returns)  # every seed's envs finish together (the same horizon)
        if alive[i]:
            all_returns += returns
            batch_returns[i] = returns
            rows[i] += [(c.iteration, c.frames, c.episodes + j + 1, names.TRAIN_RETURN, r)
                        for j, r in enumerate(returns)]
    c.episodes += finished
    for i in range(k):
        if batch_returns[i]:
            at = (c.iteration, c.frames, c.episodes)
            rows[i] += [(*at, names.TRAIN_RETURN_MEAN, statistics.fmean(batch_returns[i])),
                        (*at, names.TRAIN_RETURN_STD, statistics.pstdev(batch_returns[i]))]
        rows[i] += [(c.iteration, c.frames, c.episodes, name, v[i]) for name, v in stats.items()]
    return rows, all_returns


def finished_episodes(reward: torch.Tensor, done: torch.Tensor, running: torch.Tensor) -> list[float]:
    """Returns of the episodes that ended in this [envs, time] batch, in (time, env) order; updates `running`."""
    returns: list[float] = []
    cum = reward.cumsum(dim=1)
    base = torch.zeros_like(running)
    ends = done.nonzero().tolist()
    for env_idx, t in sorted(ends, key=lambda e: (e[1], e[0])):
        returns.append(float(running[env_idx] + cum[env_idx, t] - base[env_idx]))
        running[env_idx] = 0.0
        base[env_idx] = cum[env_idx, t]
    running += cum[:, -1] - base
    return returns


def save_checkpoints(run: GroupRun, cfgs: list[RunConfig], files: list[CellFiles], alive: list[bool]
                     ) -> Path | None:
    """Each live seed's checkpoint: its networks, its slice of the optimiser, its envs and generator, the counters;
    returns the first one written."""
    c, n_envs, saved = run.counters, cfgs[0].env.num_envs, None
    optim_state = run.update.optim.state_dict()  # once per checkpoint, sliced per seed
    for i in range(len(cfgs)):
        if not alive[i]:
            continue
        actor, critic = run.group.sync_solo(i)
        path = files[i].save_checkpoint(c.episodes, c.iteration, {
            "version": CHECKPOINT_VERSION, "actor": actor.state_dict(), "critic": critic.state_dict(),
            "optim": solo_adam(optim_state, i), "env": run.env.block_state(i), "counters": dataclasses.asdict(c),
            "running_return": run.running[i * n_envs:(i + 1) * n_envs].cpu(),
            "rng": {"noise": run.group.generators[i].get_state()}, "group": [cf.seed for cf in cfgs]})
        saved = saved or path
    return saved


def evaluate_only(cfgs: list[RunConfig], files: list[CellFiles], device: torch.device, threads: CellThreads,
                  compiled: bool = False) -> list[dict[str, Any]]:
    """Policies that are not trained (the PI baseline): evaluated and audited once, at mark 0, as one group."""
    for f in files:
        f.clear_tables()
    group = build_group(cfgs, device)
    means = [gaussian_head(a).mean for a in group.solo_actors]
    metrics = evaluate_group(cfgs[0], gaussian_head(group.actor).mean, means, device, 0, files, threads,
                             compile=compiled)
    for f, m in zip(files, metrics, strict=True):
        f.curve.append(curve_rows(m, 0, 0, 0))
    return [summarize(c, f) for c, f in zip(cfgs, files, strict=True)]
