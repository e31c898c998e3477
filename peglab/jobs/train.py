"""Job `cell`: train a replicate group (one or more seeds of a cell) with PPO, evaluating at the scale's marks and
checkpointing so that it resumes exactly.

    configs -> PegEnv of K x num_envs -> stacked actor/critic -> Collector -> GAE on [K envs, time]
            -> ppo_update per seed -> each seed's cell files

Every seed of the group is an independent replicate (peglab.replicas, peglab.ppo): its own generators (init,
trajectories, exploration noise, minibatch order), advantage normalisation, gradient clip, Adam state, files and
checkpoints; a lone cell is a group of one. A seed whose numbers go non-finite is marked failed, saying where, and
the others go on.

Training is indexed by episodes (one `train_horizon`-step trajectory per env). At the scale's checkpoint marks the
cell saves everything needed to continue exactly (networks, optimiser, env state and generator, every RNG,
counters); rerunning the cell resumes from its latest checkpoint and cuts its tables back to it, so a resumed run
writes the same rows as one run straight through. An untrained algorithm (the PI baseline) is evaluated once.
"""

from __future__ import annotations

import dataclasses
import math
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
from peglab.policy import action_std, build_group, collection_policy, gaussian_head
from peglab.ppo import UpdateStep, finished_episodes, make_loss, minibatches_per_update, ppo_update
from peglab.progress import Progress
from peglab.protocol import curve_rows, evaluate_group, summarize
from peglab.store import CellFiles
from peglab.threads import CellThreads

CHECKPOINT_VERSION = 2  # 2: per-seed generators (replicate groups)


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
    checkpoint: Path | None  # the first live seed's checkpoint written at this iteration, if any
    group: Any = None  # the group's networks (peglab.policy.Group), for tests that poison one seed


def common_checkpoint(files: list[CellFiles]) -> str | None:
    """The latest checkpoint every one of these cells holds (its file name), None if they share none.

    A group resumes together from it: a kill between two seeds' checkpoint writes leaves one seed a checkpoint
    ahead, and that seed is cut back to the common one, so every seed's run continues exactly as one group."""
    shared = None
    for f in files:
        have = {p.name for p in f.checkpoints.glob("ep*-it*.pt")} if f.checkpoints.is_dir() else set()
        shared = have if shared is None else shared & have
    return max(shared) if shared else None


def _fresh_or_resumed(files: CellFiles, checkpoint: str | None) -> dict[str, Any] | None:
    """The named checkpoint's state (the cell's tables cut back to it), or None for a fresh start (tables
    cleared)."""
    if checkpoint is None:  # a fresh start: drop rows a run that died before its first checkpoint may have left
        files.clear_tables()
        return None
    ckpt_path = files.checkpoints / checkpoint
    state = files.load_checkpoint(ckpt_path)
    if state.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {ckpt_path} has version {state.get('version')!r}, this peglab writes "
                         f"{CHECKPOINT_VERSION}; delete the cell folder to start over")
    c = Counters(**state["counters"])
    files.curve.keep(lambda r: int(r["iteration"]) <= c.iteration)
    files.eval.keep(lambda r: int(r[names.EVAL_MARK]) <= c.episodes)
    files.audit.keep(lambda r: int(r[names.EVAL_MARK]) <= c.episodes)
    LOG.info(f"{files.root.name}: resuming from {ckpt_path.name} (episode {c.episodes}, frames {c.frames})")
    return state


def _stack_adam(states: list[dict[str, Any]]) -> dict[str, Any]:
    """One Adam state for the group from each seed's solo Adam state (elementwise: the stack is exact)."""
    first = states[0]
    stacked = {}
    for j, entry in first["state"].items():
        stacked[j] = {"step": entry["step"].clone(),
                      **{k: torch.stack([s["state"][j][k] for s in states]) for k in entry if k != "step"}}
    return {"state": stacked, "param_groups": first["param_groups"]}


def _solo_adam(sd: dict[str, Any], i: int) -> dict[str, Any]:
    """Seed i's slice of the group's Adam state dict `sd`: what a lone cell's Adam would hold."""
    return {"state": {j: {k: (v.clone() if k == "step" else v[i].clone()) for k, v in entry.items()}
                      for j, entry in sd["state"].items()},
            "param_groups": sd["param_groups"]}


def _finite_per_seed(tensors: list[torch.Tensor], k: int) -> list[bool]:
    ok = torch.stack([torch.isfinite(t.detach().reshape(k, -1)).all(-1) for t in tensors]).all(0)
    return ok.tolist()


def evaluate_only(cfgs: list[RunConfig], files: list[CellFiles], device: torch.device, threads: CellThreads,
                  compiled: bool = False) -> list[dict[str, Any]]:
    """Policies that are not trained (the PI baseline): evaluated and audited once, at mark 0, as one group."""
    for f in files:
        f.clear_tables()
    group = build_group(cfgs, device)
    means = [gaussian_head(a).mean for a in group.solo_actors]
    metrics = evaluate_group(cfgs[0], gaussian_head(group.actor).mean, means, device, 0, files, threads.evaluate,
                             compile=compiled)
    for f, m in zip(files, metrics, strict=True):
        f.curve.append(curve_rows(m, 0, 0, 0))
    return [summarize(c, f) for c, f in zip(cfgs, files, strict=True)]


def train_group(cfgs: list[RunConfig], files: list[CellFiles], device: torch.device, threads: CellThreads,
                callback: Callable[[CellEvent], None] | None, stop: StopRequests,
                on_failed: Callable[[int, str], None], *, compiled: bool = False) -> list[dict[str, Any] | None]:
    """Train the seeds of `cfgs` (one config per seed, equal but for `seed`) as one group, from the latest
    checkpoint they all hold (`common_checkpoint`); `files[k]` is seed k's cell. A seed that goes non-finite is
    reported through `on_failed(k, message)` and dropped; `compiled`: the update and the evaluation rollout run compiled
    (peglab.compiling). Returns each seed's summary (None for a failed one)."""
    k = len(cfgs)
    cfg = cfgs[0]
    n_envs = cfg.env.num_envs
    checkpoint = common_checkpoint(files)
    states = [_fresh_or_resumed(f, checkpoint) for f in files]
    resumed = checkpoint is not None
    group = build_group(cfgs, device, states if resumed else None)
    env = PegEnv(cfg.env, seed=[c.seed for c in cfgs], device=device)
    params = group.params()
    # fused: Adam's update in one kernel (the same formula; 0.4 ms against foreach's 1.3 ms per 3x32 group-of-5 step)
    optim = torch.optim.Adam(params, lr=cfg.algo.lr, eps=cfg.algo.adam_eps, fused=True)
    counters, running = Counters(), torch.zeros(k * n_envs, device=device)
    if resumed:
        optim.load_state_dict(_stack_adam([s["optim"] for s in states]))
        env.load_blocks([s["env"] for s in states])
        counters = Counters(**states[0]["counters"])
        running = torch.cat([s["running_return"] for s in states]).to(device)
        for g, s in zip(group.generators, states, strict=True):
            g.set_state(s["rng"]["noise"])
    alive = [True] * k

    def fail(i: int, message: str) -> None:
        alive[i] = False
        on_failed(i, message)

    # The collector probes its policy once when built: the generators are restored after, so the probe's draw is
    # not on any seed's stream.
    saved_rng = [g.get_state() for g in group.generators]
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        collector = Collector(env, collection_policy(group.actor, cfg, group.generators),
                              frames_per_batch=cfg.algo.frames_per_batch * k, total_frames=-1, device=device,
                              auto_register_policy_transforms=False,
                              track_traj_ids=False)  # nothing reads ("collector", "traj_ids"); ~15% of collection
    for g, st in zip(group.generators, saved_rng, strict=True):
        g.set_state(st)
    loss_module, gae = make_loss(cfg, group.actor, group.critic)
    loss_module.to(device)  # its coefficient buffers live with the networks
    update = UpdateStep(loss_module, optim, params, cfg.algo.max_grad_norm, compile=compiled,
                        warmup=minibatches_per_update(cfg))  # full guards for one whole update
    mirrors = [make_mirror(c.logger, f.root, to_dict(c), counters.frames if resumed else None)
               for c, f in zip(cfgs, files, strict=True)]
    progress = Progress(cfg.progress, total=cfg.scale.episodes, initial=counters.episodes)
    ckpt_marks = [m for m in cfg.scale.checkpoint_marks if m > counters.episodes]
    eval_marks = [m for m in cfg.scale.eval_marks if m > counters.episodes]
    try:
        if counters.episodes < cfg.scale.episodes:
            for batch in collector:
                # ALGO LOGIC: a batch of K seeds x num_envs x steps_per_env transitions, advantages, value targets
                counters.iteration += 1
                counters.frames += batch.numel() // k
                where = f"at iteration {counters.iteration} (episodes {counters.episodes}, frames {counters.frames})"
                for i, ok in enumerate(_finite_per_seed([batch["action"]], k)):
                    if alive[i] and not ok:
                        fail(i, f"non-finite actions in the collected batch {where}")
                if not all(alive):  # a failed seed's rows hold NaN: zeros instead, so that GAE keeps its output keys
                    batch = batch.apply(lambda x: x.nan_to_num() if x.is_floating_point() else x)
                with torch.no_grad():
                    gae(batch)
                # ALGO LOGIC: the PPO update (peglab.ppo), per seed; a non-finite number stops that seed, saying where
                stats = ppo_update(batch.reshape(k, -1), update, cfg, group.generators)
                finite_params = _finite_per_seed(params, k)
                for i in range(k):
                    bad = [f"{name} = {v[i]}" for name, v in stats.items() if not math.isfinite(v[i])]
                    if alive[i] and bad:
                        fail(i, f"non-finite {bad[0]} in the PPO update {where}")  # the first, as computed
                    elif alive[i] and not finite_params[i]:
                        fail(i, f"non-finite parameters after the PPO update {where}")
                # PLUMBING: the curve's rows, the evaluation protocol at its marks, checkpoints, progress, stopping
                stats[names.ACTION_STD] = action_std(group.actor)
                rows: list[list[tuple]] = [[] for _ in range(k)]
                all_returns = []
                reward, done = batch["next", "reward"].squeeze(-1), batch["next", "done"].squeeze(-1)
                finished = 0
                for i in range(k):
                    block = slice(i * n_envs, (i + 1) * n_envs)
                    returns = finished_episodes(reward[block], done[block], running[block])
                    finished = len(returns)
                    if alive[i]:
                        all_returns += returns
                        rows[i] += [(counters.iteration, counters.frames, counters.episodes + j + 1,
                                     names.TRAIN_RETURN, r) for j, r in enumerate(returns)]
                counters.episodes += finished
                for i in range(k):
                    rows[i] += [(counters.iteration, counters.frames, counters.episodes, name, v[i])
                                for name, v in stats.items()]
                while eval_marks and eval_marks[0] <= counters.episodes:
                    mark = eval_marks.pop(0)
                    live = [f if alive[i] else None for i, f in enumerate(files)]
                    means = [gaussian_head(group.sync_solo(i)[0]).mean if alive[i] else None for i in range(k)]
                    evals = evaluate_group(cfg, gaussian_head(group.actor).mean, means, device, mark, live,
                                           threads.evaluate, compile=compiled)
                    for i in range(k):
                        if alive[i]:
                            rows[i] += curve_rows(evals[i], counters.iteration, counters.frames, counters.episodes)
                for i in range(k):
                    if alive[i]:
                        files[i].curve.append(rows[i])
                        mirrors[i].log(rows[i])
                saved = None
                done_training = counters.episodes >= cfg.scale.episodes
                at_mark = bool(ckpt_marks) and ckpt_marks[0] <= counters.episodes
                if at_mark or done_training or stop.requested:
                    while ckpt_marks and ckpt_marks[0] <= counters.episodes:
                        ckpt_marks.pop(0)
                    optim_state = optim.state_dict()  # once per checkpoint, sliced per seed
                    for i in range(k):
                        if not alive[i]:
                            continue
                        actor, critic = group.sync_solo(i)
                        path = files[i].save_checkpoint(counters.episodes, counters.iteration, {
                            "version": CHECKPOINT_VERSION, "actor": actor.state_dict(),
                            "critic": critic.state_dict(), "optim": _solo_adam(optim_state, i),
                            "env": env.block_state(i), "counters": dataclasses.asdict(counters),
                            "running_return": running[i * n_envs:(i + 1) * n_envs].cpu(),
                            "rng": {"noise": group.generators[i].get_state()},
                            "group": [c.seed for c in cfgs]})
                        saved = saved or path
                progress.update(counters.episodes, counters.frames, all_returns)
                if not any(alive):
                    break
                if stop.requested and not done_training:
                    written = saved.name if saved is not None else "none"
                    raise CellInterrupted(stop.signum, f"interrupted by {signal.Signals(stop.signum).name} {where}; "
                                                       f"checkpoint {written} written: rerun to resume")
                if callback is not None:
                    callback(CellEvent(counters=counters, checkpoint=saved, group=group))
                if done_training:
                    break
    finally:
        progress.close()
        for m in mirrors:
            m.close()
        collector.shutdown()
    return [summarize(c, f) if alive[i] else None for i, (c, f) in enumerate(zip(cfgs, files, strict=True))]
