"""The evaluation protocol (docs/protocol.md): the deterministic policy at a mark, rolled out on the test
trajectories of each distribution and audited for stability; the rows each writes; a cell's headline summary.

Every cell evaluates on the same trajectories (`eval_seed`) and audits the same draws (`audit_seed`), so cells
compare trajectory by trajectory.
"""

from __future__ import annotations

import math
import time
from typing import Any

import torch
from torch import nn

from peglab import names
from peglab.algos import spec
from peglab.cells.store import CellFiles
from peglab.config import DISTRIBUTIONS, RunConfig
from peglab.envs import task
from peglab.evaluation.failures import CLASSES as FAILURE_CLASSES
from peglab.evaluation.rollout import rollout
from peglab.learning.policy import mean_module
from peglab.runtime.logs import LOG
from peglab.runtime.threads import CellThreads, torch_threads
from peglab.stability.audit import audit_policy
from peglab.stability.bounds import CertifiedBounds
from peglab.stability.equilibrium import KINDS as EQUILIBRIUM_KINDS
from peglab.stability.equilibrium import Equilibrium, solve_equilibrium


def eval_seed(cfg: RunConfig, distribution: str) -> int:
    """Evaluation trajectories: eval_seed (train), eval_seed + 1 (shifted); the same for every cell."""
    return cfg.eval_seed + DISTRIBUTIONS.index(distribution)


def audit_seed(cfg: RunConfig, distribution: str) -> int:
    """The audit's draws: eval_seed + 2 (train), eval_seed + 3 (shifted)."""
    return cfg.eval_seed + len(DISTRIBUTIONS) + DISTRIBUTIONS.index(distribution)


def audit_bounds(cfg: RunConfig) -> CertifiedBounds | None:
    """The certified set the audit checks against, through the registry: the policy's algorithm's own, or, where
    it certifies nothing, the reference algorithm's default (C-PPO's, training range: `registry.audit_reference`);
    none on a task that has no certified set derived (`Task.certifies`)."""
    if not task(cfg.env.name).certifies:
        return None
    return spec(cfg.algo.name).certified_set(cfg.env, cfg.algo)


Metrics = dict[str, float]  # a policy's headline numbers at one mark, "<metric>/<distribution>" -> value


def curve_rows(metrics: Metrics, iteration: int, frames: int, episodes: int) -> list[tuple]:
    """A mark's metrics as curve.csv rows, stamped with the training counters the caller knows."""
    return [(iteration, frames, episodes, name, value) for name, value in metrics.items()]


def rollout_test_set(cfg: RunConfig, policy: nn.Module, distribution: str, *, device: torch.device | str = "cpu",
                     replicas: int = 1, compile: bool = False) -> dict[str, torch.Tensor]:
    """The stability test's rollout of a mean action `policy` (inputs as the cell's algorithm gives them): the cell's
    `scale.eval_trajectories` test trajectories of `distribution` for `env.test_horizon` steps, with its failure
    classes (`peglab.evaluation.rollout`). One call for every evaluator, so that another implementation's policy is
    tested on the same trajectories the same way."""
    return rollout(policy, cfg.env, n=cfg.scale.eval_trajectories, horizon=cfg.env.test_horizon,
                   seed=eval_seed(cfg, distribution), distribution=distribution,
                   integral_input=cfg.algo.integral_input, final_window=cfg.final_window, device=device,
                   tail_window=cfg.scale.failure_window, replicas=replicas, compile=compile)


def evaluate_policy(cfg: RunConfig, actor, device: torch.device, mark: int, files: CellFiles,
                    threads: int | CellThreads = 0, compile: bool = False) -> Metrics:
    """Evaluate and audit one deterministic policy with `threads` torch threads (0: as set; a CellThreads: its
    `evaluate` for the audit, its `rollout` for the rollouts); write eval and audit rows; return its metrics (a
    group of one: `evaluate_group`)."""
    policy = mean_module(actor)
    return evaluate_group(cfg, policy, [policy], device, mark, [files], threads, compile=compile)[0]


def batched_rollouts(device: torch.device) -> bool:
    """Whether a group's policies roll out as one batch (on a GPU) or one after the other (on a CPU).

    On a CPU the rollout is bound by the policy's own arithmetic (most of a 3x32 step is the MLP), so K policies
    cost K times one whatever the batching, and one batch of 5 x 8000 trajectories measured slower than five
    rollouts of 8000 (the larger arrays leaving the caches: `make bench`, docs/performance.md). On a GPU one
    batch of K is the point: the per-step launch cost is paid once."""
    return device.type == "cuda"


def evaluate_group(cfg: RunConfig, group_policy: nn.Module, policies: list[nn.Module | None], device: torch.device,
                   mark: int, files: list[CellFiles | None], threads: int | CellThreads = 0,
                   batched: bool | None = None, compile: bool = False) -> list[Metrics | None]:
    """Evaluate and audit a replicate group's K deterministic policies at one mark, all on the same test
    trajectories: one batched rollout of all K (`group_policy`, peglab.learning.replicas) or one rollout per policy
    (`policies[k]`, seed k's solo mean module; `batched` None: `batched_rollouts(device)`), and each policy's
    audit. Seed k's eval and audit rows go to `files[k]`; its metrics come back as the k-th entry. A seed whose
    `files[k]` is None (failed) is neither written nor returned. `compile`: the rollouts run compiled
    (peglab.runtime.compiling)."""
    batched = batched_rollouts(device) if batched is None else batched
    if not isinstance(threads, CellThreads):
        threads = CellThreads(train=threads, evaluate=threads)
    with torch_threads(threads.evaluate):
        return _evaluate_group(cfg, group_policy, policies, device, mark, files, batched, compile, threads.rollouts)


def _evaluate_group(cfg: RunConfig, group_policy: nn.Module, policies: list[nn.Module | None],
                    device: torch.device, mark: int, files: list[CellFiles | None], batched: bool = True,
                    compile: bool = False, rollout_threads: int = 0) -> list[Metrics | None]:
    k = len(files)
    members = [i for i in range(k) if files[i] is not None]
    bounds = audit_bounds(cfg)
    policies_text = f"{len(members)} polic{'y' if len(members) == 1 else 'ies'} x " if k > 1 else ""  # a group
    for dist in cfg.audit.distributions:
        LOG.info(f"auditing episode {mark}: {policies_text}{cfg.audit.samples} draws, {dist} distribution")
        start = time.perf_counter()
        for i in members:
            res = audit_policy(policies[i], cfg.env, cfg.audit, integral_input=cfg.algo.integral_input,
                               bounds=bounds, distribution=dist, seed=audit_seed(cfg, dist), device=device)
            files[i].audit.append((mark, dist, m, res.fractions[m], res.n[m]) for m in names.AUDIT_METRICS
                                  if m in res.fractions)  # the task's own (the peg's: all)
        LOG.info(f"auditing episode {mark}, {dist} distribution: done in {time.perf_counter() - start:.1f} s")
    metrics: list[Metrics | None] = [{} if f is not None else None for f in files]
    n = cfg.scale.eval_trajectories
    if len(members) < k:  # a failed seed's non-finite commands would poison the rollout's checks: zeros instead
        inner = group_policy

        def group_policy(*inputs: torch.Tensor) -> torch.Tensor:
            u = inner(*inputs)
            return torch.where(torch.isfinite(u), u, torch.zeros_like(u))

    def run(policy: nn.Module, dist: str, replicas: int) -> dict[str, torch.Tensor]:
        with torch_threads(rollout_threads):
            return rollout_test_set(cfg, policy, dist, device=device, replicas=replicas, compile=compile)

    for dist in cfg.scale.eval_distributions:
        how = "" if k == 1 else ", one batch" if batched else ", one policy after the other"
        LOG.info(f"evaluating episode {mark}: {policies_text}{n} test trajectories x {cfg.env.test_horizon} steps, "
                 f"{dist} distribution{how}")
        start = time.perf_counter()
        if batched or k == 1:
            res = run(group_policy, dist, k)
            per_seed = {name: v.reshape(k, n) for name, v in res.items()}
        else:  # one policy after the other: each seed's own rows, stacked as the batch would give them
            runs = {i: run(policies[i], dist, 1) for i in members}
            first = runs[members[0]]
            per_seed = {name: torch.stack([runs[i][name] if i in runs else torch.zeros_like(v) for i in range(k)])
                        for name, v in first.items()}
        start_pred = time.perf_counter()
        for i in members:
            per_seed |= _predictions(cfg, policies[i], per_seed, i, device)
        predicted_s = time.perf_counter() - start_pred
        for i in members:
            cols = {name: v[i].cpu().tolist() for name, v in per_seed.items()}
            classes = cols.get(names.FAILURE_CLASS)  # absent with scale.failure_window=0: the column stays empty
            cols[names.FAILURE_CLASS] = [FAILURE_CLASSES[c] for c in classes] if classes is not None else [""] * n
            cols[names.PRED_KIND] = [EQUILIBRIUM_KINDS[c] for c in cols[names.PRED_KIND]]
            files[i].eval.append([mark, dist, j, *(cols[c][j] for c in files[i].eval.columns[3:])] for j in range(n))
            err = per_seed[names.FINAL_ERROR][i]
            summary = {names.EVAL_RETURN: float(per_seed[names.RETURN_TRAIN_HORIZON][i].mean())}
            for metric, thr in names.ERROR_THRESHOLDS.items():
                summary[metric] = float((err > thr).float().mean())
            metrics[i] |= {f"{metric}/{dist}": value for metric, value in summary.items()}
        LOG.info(f"evaluating episode {mark}, {dist} distribution: done in {time.perf_counter() - start:.1f} s, of "
                 f"which the audit of each test trajectory {predicted_s:.1f} s")
    return metrics


def predict(cfg: RunConfig, policy: nn.Module, traj: dict[str, torch.Tensor]) -> Equilibrium:
    """The audit's prediction of the test trajectories `traj` ([N] parameters and goals) under the mean action
    `policy`: the closed loop's own equilibrium of each, with the cell's audit settings (the evaluation's and a
    re-audit's, alike)."""
    return solve_equilibrium(policy, cfg.env, traj, integral_input=cfg.algo.integral_input,
                             iters=cfg.audit.newton_iters, rho_tol=cfg.audit.rho_tol)


def _predictions(cfg: RunConfig, policy: nn.Module, per_seed: dict[str, torch.Tensor], i: int,
                 device: torch.device) -> dict[str, torch.Tensor]:
    """The audit's prediction of seed i's test trajectories from their own (mu, goal) draws (the rollout's
    outputs carry them), as [K, n] columns beside the rollout's (rows of the other seeds stay as they are)."""
    t = task(cfg.env.name)
    eq = predict(cfg, policy, {name: per_seed[name][i].to(device) for name in (*t.params, *t.goals)})
    out = {}
    for name, value in ((names.PRED_ERROR, eq.predicted_error), (names.PRED_KIND, eq.kind), (names.PRED_RHO, eq.rho)):
        column = per_seed.get(name)
        if column is None:
            column = torch.zeros(per_seed[names.FINAL_ERROR].shape, dtype=value.dtype, device=value.device)
        column = column.clone()
        column[i] = value.to(column.device)
        out[name] = column
    return out


def _finite_or_none(v: float) -> float | None:
    """JSON has no NaN: a fraction over no samples (e.g. no unclipped contact state) is null."""
    return v if math.isfinite(v) else None


def last_eval_mark(evals: list[dict[str, str]]) -> int | None:
    """The latest mark of a cell's eval rows (None without any): the one its summary reports."""
    return max((int(r[names.EVAL_MARK]) for r in evals), default=None)


def audit_summary(audit_rows: list[dict[str, str]], mark: int | None) -> dict[str, float | None]:
    """A summary's audit section: the audit rows of `mark` as {distribution/metric: value}."""
    return {f"{r[names.DISTRIBUTION]}/{r['metric']}": _finite_or_none(float(r["value"]))
            for r in audit_rows if int(r[names.EVAL_MARK]) == mark}


def summarize(cfg: RunConfig, files: CellFiles) -> dict[str, Any]:
    """Headline numbers of a finished cell, read back from its own tables."""
    curve = files.curve.read()
    returns = [float(r["value"]) for r in curve if r["metric"] == names.TRAIN_RETURN]
    k = names.tenth(len(returns))
    evals = files.eval.read()
    last_mark = last_eval_mark(evals)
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
        "scale": cfg.scale.name,
        "episodes": len(returns),
        names.TRAIN_RETURN_FIRST: sum(returns[:k]) / k if returns else None,
        names.TRAIN_RETURN_LAST: sum(returns[-k:]) / k if returns else None,
        "eval_mark": last_mark,
        "final_error_fractions": fractions,
        "audit": audit_summary(files.audit.read(), last_mark),
        "cell_dir": str(files.root),
    }


def _percent(v: float | None) -> str:
    return "n/a" if v is None or v != v else f"{100 * v:.2f}%"


# Below this many training episodes a policy is not trained yet: after scale=tiny's 32 every test trajectory ends
# above 0.2, and the earliest mark measured, 400, is where cppo 3x32 first reaches the goal
# (docs/results/learning-compiled).
SMOKE_EPISODES = 100
UNTRAINED_FAILURES = 0.5  # ... and the note only where the policy's own numbers look untrained: this share or
# more of its test trajectories (train distribution) end above 0.2 (C-PPO's certified mean settles from the start)


def smoke_note(summary: dict) -> str | None:
    """The line a summary of a policy evaluated after fewer than SMOKE_EPISODES training episodes gets, where at
    least UNTRAINED_FAILURES of its test trajectories failed (none for an untrained baseline, evaluated at mark 0)."""
    mark = summary.get("eval_mark")
    if mark is None or not 0 < mark < SMOKE_EPISODES:
        return None
    train = (summary.get("final_error_fractions") or {}).get("train")
    if train and train.get(names.FRAC_ERR_GT_02, 1.0) < UNTRAINED_FAILURES:
        return None
    budget = f"scale={summary['scale']}" if summary.get("scale") else "this budget"
    return (f"  note: {budget} ({mark} episodes) is a smoke-test budget: the policy is not trained yet (failures "
            f"near 100% are expected; scale=quick trains it, ~2000 episodes)")


def audit_legend(indent: str = "    ", shown: tuple[str, ...] = names.AUDIT_SHOWN) -> str:
    """What the summary's audit fractions mean, a line each (those `shown`: the task's), and where the audit is
    described."""
    return "\n".join([*(f"{indent}{m}: {names.AUDIT_MEANINGS[m]}" for m in shown),
                      f"{indent}(every audit fraction: {names.AUDIT_DOC})"])


def format_summary(summary: dict) -> str:
    """A summary (`summarize`) as the lines a finished cell prints."""
    lines = [f"peglab: cell done: {summary['cell_dir']}"]
    first, last = summary[names.TRAIN_RETURN_FIRST], summary[names.TRAIN_RETURN_LAST]
    if first is not None:
        lines.append(f"  training return (mean per episode): first 10% {first:.1f}, last 10% {last:.1f} "
                     f"over {summary['episodes']} episodes")
    for dist, d in summary["final_error_fractions"].items():
        fr = ", ".join(f"> {thr}: {100 * d[m]:.2f}%" for m, thr in names.ERROR_THRESHOLDS.items())
        lines.append(f"  final error on {d['n']} test trajectories ({dist} distribution, episode "
                     f"{summary['eval_mark']}): {fr}")
    if summary.get("audit"):
        for dist in dict.fromkeys(k.split("/")[0] for k in summary["audit"]):
            fr = ", ".join(f"{m} {_percent(summary['audit'][f'{dist}/{m}'])}" for m in names.AUDIT_SHOWN
                           if f"{dist}/{m}" in summary["audit"])  # an older cell's audit has no pred_gt_*
            lines.append(f"  stability audit ({dist} distribution): {fr}")
        lines.append(audit_legend())
    if note := smoke_note(summary):
        lines.append(note)
    files = (names.CONFIG_FILE, names.PROVENANCE_FILE, names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE,
             names.SUMMARY_FILE, names.CHECKPOINT_DIR + "/", names.DONE_FILE)
    lines.append(f"  files: {' '.join(files)} (see docs/outputs.md)")
    return "\n".join(lines)
