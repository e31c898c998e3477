"""One training cell: a function of (config, folder) that trains, evaluates and writes the cell's files.

    config -> PegEnv -> actor/critic -> Collector -> GAE on [envs, time] -> ClipPPOLoss minibatches -> cell files

Training is indexed by episodes (one `train_horizon`-step trajectory per env). At the scale's checkpoint marks the
cell saves everything needed to continue exactly (networks, optimiser, env state and generator, every RNG,
counters); rerunning the cell resumes from its latest checkpoint and cuts its tables back to it, so a resumed run
writes the same rows as one run straight through.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.collectors import Collector
from torchrl.modules import IndependentNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from peglab import names
from peglab.algos import spec
from peglab.config import DISTRIBUTIONS, ConstraintConfig, RunConfig, to_dict
from peglab.device import resolve_device
from peglab.env import PegEnv
from peglab.evaluate import rollout
from peglab.failures import CLASSES as FAILURE_CLASSES
from peglab.identity import cell_name
from peglab.interrupts import CellInterrupted, StopRequests
from peglab.logs import LOG
from peglab.mirror import make_mirror
from peglab.policy import (
    action_std,
    build_actor,
    build_critic,
    collection_policy,
    gaussian_head,
    mean_module,
)
from peglab.progress import Progress
from peglab.stability.audit import METRICS as AUDIT_METRICS
from peglab.stability.audit import audit_policy
from peglab.stability.bounds import CertifiedBounds, certified_bounds
from peglab.store import CellFiles, config_diff, sha256_file
from peglab.threads import CellThreads, cell_threads, torch_threads

CHECKPOINT_VERSION = 1


def eval_seed(cfg: RunConfig, distribution: str) -> int:
    """Evaluation trajectories: eval_seed (train), eval_seed + 1 (shifted); the same for every cell."""
    return cfg.eval_seed + DISTRIBUTIONS.index(distribution)


def audit_seed(cfg: RunConfig, distribution: str) -> int:
    """The audit's draws: eval_seed + 2 (train), eval_seed + 3 (shifted)."""
    return cfg.eval_seed + len(DISTRIBUTIONS) + DISTRIBUTIONS.index(distribution)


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


# ------------------------------------------------------------------------------------------------ algorithm
class PegPPOLoss(ClipPPOLoss):
    """ClipPPOLoss reading the current policy's log-prob straight from the actor's Gaussian head.

    `_get_cur_log_prob` is the hook TorchRL's PPO losses name for custom log-prob logic. This one builds the very
    distribution `ProbabilisticActor.get_dist` builds (IndependentNormal(loc, scale) of the head's outputs), so the
    loss, its gradients and every statistic are the same numbers (tests/test_collection.py checks them bit for bit),
    without the TensorDictModule round trips (measured: ~0.1 ms, 5%, off a 2.1 ms minibatch forward+backward at 3x32;
    nothing measurable at 3x256)."""

    def _get_cur_log_prob(self, tensordict, params=None):
        if params is not None or self.functional:  # a functional copy or target parameters: TorchRL's own path
            return super()._get_cur_log_prob(tensordict, params)
        action = tensordict.get(self.tensor_keys.action)
        if action.requires_grad:
            raise RuntimeError(f"tensordict stored {self.tensor_keys.action} requires grad.")
        loc, scale = gaussian_head(self.actor_network)(*(tensordict.get(k) for k in self.actor_network.in_keys))
        dist = IndependentNormal(loc, scale)
        return dist.log_prob(action), dist, False


def make_loss(cfg: RunConfig, actor, critic) -> tuple[ClipPPOLoss, GAE]:
    a = cfg.algo
    loss = PegPPOLoss(
        actor, critic, clip_epsilon=a.clip_epsilon, entropy_bonus=a.entropy_coeff > 0,
        entropy_coeff=a.entropy_coeff if a.entropy_coeff > 0 else None, critic_coeff=a.critic_coeff,
        loss_critic_type="l2", normalize_advantage=a.normalize_advantage,
        clip_value=a.clip_epsilon if a.clip_value else None,
        functional=False,  # the modules' own parameters, not a functional copy: same numbers, ~8% less per minibatch
        log_explained_variance=False,  # nothing reads it: ~3% less per 3x32 minibatch forward+backward
    )
    gae = GAE(gamma=a.gamma, lmbda=a.lmbda, value_network=critic, average_gae=False)
    return loss, gae


def loss_keys(loss_module: ClipPPOLoss) -> list:
    """The batch entries a ClipPPOLoss reads when the advantage is precomputed (GAE ran on the batch)."""
    tk = loss_module.tensor_keys
    modules = (loss_module.actor_network, loss_module.critic_network)
    return list(dict.fromkeys([*(k for m in modules for k in m.in_keys), tk.action, tk.sample_log_prob,
                               tk.advantage, tk.value_target, tk.value]))


def ppo_update(data, loss_module: ClipPPOLoss, optim: torch.optim.Optimizer, params: list[torch.nn.Parameter],
               cfg: RunConfig) -> dict[str, float]:
    """`num_epochs` passes over the flat batch in `num_minibatches` shuffled minibatches; mean statistics."""
    a = cfg.algo
    sums = None  # float64 running sums, on the batch's device: no host sync per minibatch (one at the end)
    n = data.shape[0]
    steps = 0
    data = data.select(*loss_keys(loss_module))  # only what the loss reads: fewer tensors to gather per minibatch
    for _ in range(a.num_epochs):
        perm = torch.randperm(n, device=data.device)
        shuffled = data[perm]  # one gather per epoch; minibatch j is rows [j m, (j + 1) m) of it, as perm.split(m)
        for start in range(0, n, a.minibatch_size):
            out = loss_module(shuffled[start:start + a.minibatch_size])
            total = out["loss_objective"] + out["loss_critic"]
            if "loss_entropy" in out.keys():
                total = total + out["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, a.max_grad_norm, foreach=True)
            optim.step()
            stats = {names.LOSS_OBJECTIVE: out["loss_objective"], names.LOSS_CRITIC: out["loss_critic"],
                     names.KL_APPROX: out["kl_approx"], names.CLIP_FRACTION: out["clip_fraction"],
                     names.GRAD_NORM: grad_norm}
            if "loss_entropy" in out.keys():
                stats[names.LOSS_ENTROPY] = out["loss_entropy"]
            step_stats = torch.stack([v.detach().mean() for v in stats.values()]).double()
            sums = step_stats if sums is None else sums + step_stats
            steps += 1
    result = dict(zip(stats, (sums / steps).tolist(), strict=True))
    for k, v in result.items():
        if not math.isfinite(v):
            raise FloatingPointError(f"non-finite {k} = {v} in the PPO update")
    return result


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


# ------------------------------------------------------------------------------------------------ evaluation
def audit_bounds(cfg: RunConfig) -> CertifiedBounds:
    """The certified set the audit checks against: the policy's own, or C-PPO's default (training range)."""
    return certified_bounds(cfg.env, cfg.algo.constraint or ConstraintConfig())


def evaluate_policy(cfg: RunConfig, actor, device: torch.device, mark: int, counters: Counters,
                    files: CellFiles, threads: int = 0) -> list[tuple]:
    """Evaluate and audit the deterministic policy with `threads` torch threads (0: as set); write eval and audit
    rows; return curve rows."""
    with torch_threads(threads):
        return _evaluate_policy(cfg, actor, device, mark, counters, files)


def _evaluate_policy(cfg: RunConfig, actor, device: torch.device, mark: int, counters: Counters,
                     files: CellFiles) -> list[tuple]:
    policy = mean_module(actor)
    bounds = audit_bounds(cfg)
    for dist in cfg.audit.distributions:
        res = audit_policy(policy, cfg.env, cfg.audit, integral_input=cfg.algo.integral_input, bounds=bounds,
                           distribution=dist, seed=audit_seed(cfg, dist), device=device)
        files.audit.append((mark, dist, m, res.fractions[m], res.n[m]) for m in AUDIT_METRICS)
    curve_rows = []
    for dist in cfg.scale.eval_distributions:
        res = rollout(policy, cfg.env, n=cfg.scale.eval_trajectories, horizon=cfg.env.test_horizon,
                      seed=eval_seed(cfg, dist),
                      distribution=dist, integral_input=cfg.algo.integral_input, final_window=cfg.final_window,
                      device=device, tail_window=cfg.scale.failure_window)
        cols = {k: v.cpu().tolist() for k, v in res.items()}
        n = cfg.scale.eval_trajectories
        classes = cols.get(names.FAILURE_CLASS)  # absent with scale.failure_window=0: the column stays empty
        cols[names.FAILURE_CLASS] = [FAILURE_CLASSES[c] for c in classes] if classes is not None else [""] * n
        files.eval.append([mark, dist, i, *(cols[c][i] for c in names.EVAL_COLUMNS[3:])] for i in range(n))
        err = res[names.FINAL_ERROR]
        summary = {names.EVAL_RETURN: float(res[names.RETURN_TRAIN_HORIZON].mean())}
        for metric, thr in names.ERROR_THRESHOLDS.items():
            summary[metric] = float((err > thr).float().mean())
        for metric, value in summary.items():
            curve_rows.append((counters.iteration, counters.frames, counters.episodes, f"{metric}/{dist}", value))
    return curve_rows


# ------------------------------------------------------------------------------------------------ the cell
def run_cell(cfg: RunConfig, cell_dir: Path | str, *, callback: Callable[[CellEvent], None] | None = None,
             parallel_cells: int = 1, identity: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train, evaluate and write one cell into `cell_dir`; resume from its latest checkpoint if it has one.

    `parallel_cells`: how many cells run at once on this machine (the CLI reads it from the Hydra launcher);
    with `threads=auto` it sets this cell's share of the cores (peglab.threads). `identity`: the overrides that
    name the cell (peglab.identity; the CLI computes them), recorded in provenance.json and used to find a
    generalize job's training cell. Returns the cell's summary (also written to summary.json). A cell already
    marked done is not rerun.
    """
    identity = dict(identity or {})
    files = CellFiles(cell_dir)
    device = resolve_device(cfg.device)
    threads = cell_threads(cfg.threads, width=max(cfg.net.actor, cfg.net.critic), parallel_cells=parallel_cells)
    files.prepare(to_dict(cfg), restart=cfg.restart)
    with files.lock():  # raises CellBusy if another live process runs this cell
        if files.done.exists():
            LOG.info(f"cell {files.root} is done already: not rerun")
            return files.read_summary()
        files.start(str(device), threads=cfg.threads, parallel_cells=parallel_cells,
                    torch_threads={"train": threads.train, "evaluate": threads.evaluate})
        files.write_provenance(identity=identity)
        try:
            with StopRequests() as stop, torch_threads(threads.train):
                if cfg.job == "generalize":
                    summary = _generalize(cfg, files, device, threads, identity)
                elif not spec(cfg.algo.name).trained:
                    summary = _evaluate_only(cfg, files, device, threads)
                else:
                    summary = _train(cfg, files, device, threads, callback, stop)
        except CellInterrupted as exc:
            files.finish(names.INTERRUPTED, str(exc))
            raise
        except KeyboardInterrupt:
            files.finish(names.INTERRUPTED, "interrupted (KeyboardInterrupt) before a checkpoint could be written")
            raise
        except BaseException as exc:
            files.finish(names.FAILED, "".join(traceback.format_exception(exc)))
            raise
        files.mark_done(summary)
    return summary


def _rng_state(device: torch.device) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _evaluate_only(cfg: RunConfig, files: CellFiles, device: torch.device, threads: CellThreads) -> dict[str, Any]:
    """A policy that is not trained (the PI baseline): evaluated and audited once, at mark 0."""
    files.clear_tables()
    actor = build_actor(cfg, device)
    files.curve.append(evaluate_policy(cfg, actor, device, 0, Counters(), files, threads.evaluate))
    return summarize(cfg, files)


def training_cell_dir(cfg: RunConfig, over: dict[str, Any]) -> Path:
    """The folder of the training cell a generalize job reads: same identity, in the sweep folder."""
    return Path(cfg.out_dir) / cfg.name / cfg.scale.name / cell_name(to_dict(cfg), over)


def _generalize(cfg: RunConfig, files: CellFiles, device: torch.device, threads: CellThreads,
                over: dict[str, Any]) -> dict[str, Any]:
    """The generalisation test (SPEC §4): a trained cell's policy at `scale.generalization_episode`, read from
    its checkpoint (never retrained), evaluated and audited on the shifted distribution. algo=pi: evaluated as is."""
    files.clear_tables()
    mark = cfg.scale.generalization_episode
    actor = build_actor(cfg, device)
    if spec(cfg.algo.name).trained:
        source = CellFiles(training_cell_dir(cfg, over))
        if not source.config.exists():
            raise ValueError(f"no training cell at {source.root} for this generalization run: run "
                             f"experiment=stability (same name, scale and seeds) first")
        diff = [k for k in config_diff(source.read_config(), to_dict(cfg)) if k != "job"]
        if diff:
            raise ValueError(f"the training cell {source.root} ran another config (differs in: {', '.join(diff)}); "
                             "give this run the same overrides as the training run")
        ckpt = source.checkpoint_at(mark, cfg.env.num_envs)
        state = source.load_checkpoint(ckpt)
        actor.load_state_dict(state["actor"])
        files.write_provenance(source_checkpoint=str(ckpt), source_checkpoint_sha256=sha256_file(ckpt),
                               source_episodes=state["counters"]["episodes"])
    shifted = dataclasses.replace(cfg, scale=dataclasses.replace(cfg.scale, eval_distributions=["shifted"]),
                                  audit=dataclasses.replace(cfg.audit, distributions=["shifted"]))
    files.curve.append(evaluate_policy(shifted, actor, device, mark, Counters(episodes=mark), files,
                                       threads.evaluate))
    return summarize(cfg, files)


def _train(cfg: RunConfig, files: CellFiles, device: torch.device, threads: CellThreads,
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
                counters.iteration += 1
                counters.frames += batch.numel()
                with torch.no_grad():
                    gae(batch)
                where = f"at iteration {counters.iteration} (episodes {counters.episodes}, frames {counters.frames})"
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


def _finite_or_none(v: float) -> float | None:
    """JSON has no NaN: a fraction over no samples (e.g. no unclipped contact state) is null."""
    return v if math.isfinite(v) else None


def summarize(cfg: RunConfig, files: CellFiles) -> dict[str, Any]:
    """Headline numbers of a finished cell, read back from its own tables."""
    curve = files.curve.read()
    returns = [float(r["value"]) for r in curve if r["metric"] == names.TRAIN_RETURN]
    k = max(1, len(returns) // 10)
    evals = files.eval.read()
    last_mark = max((int(r[names.EVAL_MARK]) for r in evals), default=None)
    fractions: dict[str, dict[str, float]] = {}
    for r in evals:
        if int(r[names.EVAL_MARK]) != last_mark:
            continue
        d = fractions.setdefault(r[names.DISTRIBUTION], {"n": 0, **{m: 0 for m in names.ERROR_THRESHOLDS}})
        d["n"] += 1
        for metric, thr in names.ERROR_THRESHOLDS.items():
            d[metric] += float(r[names.FINAL_ERROR]) > thr
    for d in fractions.values():
        for metric in names.ERROR_THRESHOLDS:
            d[metric] = d[metric] / d["n"]
    return {
        "episodes": len(returns),
        "train_return_first_10pct": sum(returns[:k]) / k if returns else None,
        "train_return_last_10pct": sum(returns[-k:]) / k if returns else None,
        "eval_mark": last_mark,
        "final_error_fractions": fractions,
        "audit": {f"{r[names.DISTRIBUTION]}/{r['metric']}": _finite_or_none(float(r["value"]))
                  for r in files.audit.read() if int(r[names.EVAL_MARK]) == last_mark},
        "cell_dir": str(files.root),
    }
