"""Evaluating a cell after the fact (`peglab evaluate`, `Cell.evaluate`, `peglab audit`, `Cell.audit`): the
evaluation protocol (peglab.evaluation.protocol) on the deterministic policy of any cell folder at one of its checkpoint
marks, on either distribution, with any number of test trajectories.

The cell's own tables are never touched: an evaluation's rows go to
`<cell>/evaluations/<distribution>-ep<episodes>-n<trajectories>/` (eval.csv, audit.csv, summary.json with the
checkpoint read and its sha256), written in a `.partial` folder first and renamed when complete, so a stopped
evaluation leaves the previous one whole. An evaluation already on disk of the same checkpoint (its sha256),
distribution, test trajectories and audit draws is read, not redone (the same rows would come back: the test
trajectories are peglab.evaluation.protocol.eval_seed's); `force=True` (`--force`) redoes it and replaces it. An
untrained policy (the PI baseline) is evaluated as built, at episode 0.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from peglab import names
from peglab.algos import spec
from peglab.cells.checkpoints import cell_config, policy_at
from peglab.cells.store import CellFiles, atomic_write, checkpoint_episodes, now, sha256_file
from peglab.config import DISTRIBUTIONS, RunConfig
from peglab.evaluation.costs import evaluation_seconds
from peglab.evaluation.protocol import audit_bounds, audit_seed, evaluate_policy
from peglab.learning.policy import mean_module
from peglab.runtime import compiling, speedups
from peglab.runtime.device import resolve_device
from peglab.runtime.logs import LOG
from peglab.runtime.progress import duration
from peglab.runtime.threads import cell_threads
from peglab.stability.audit import audit_policy


@dataclass
class Evaluation:
    """One evaluation of a cell's policy: where its rows are, and its headline numbers."""

    path: Path  # the folder holding eval.csv, audit.csv, summary.json
    mark: int  # training episodes of the checkpoint evaluated (0: an untrained policy)
    distribution: str
    trajectories: int
    metrics: dict[str, float]  # eval_return, frac_final_error_gt_0.4, frac_final_error_gt_0.2
    audit: dict[str, float]  # the audit's fractions (peglab.names.AUDIT_METRICS)
    checkpoint: str | None  # the checkpoint file read (None: the policy as built)

    @property
    def rows(self):
        """eval.csv as a pandas DataFrame: one row per test trajectory."""
        import pandas as pd

        return pd.read_csv(self.path / names.EVAL_FILE)

    @property
    def confusion(self):
        """The audit's per-trajectory predictions against the measured final errors, one row per threshold (0.2,
        0.4): TP, FP, FN, TN, precision, recall, the recall over failures not at the box edge and per failure kind
        (peglab.evaluation.confusion); no rows for an evaluation written before the predictions."""
        from peglab.evaluation.confusion import confusions

        env = cell_config(CellFiles(self.path.parent.parent)).env
        box = [list(env.u_x_clip), list(env.u_z_clip)] if hasattr(env, "u_x_clip") else [None, None]  # the peg's
        return confusions(self.rows, *box)


def _check_distribution(distribution: str) -> None:
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution={distribution!r}: allowed values are {', '.join(DISTRIBUTIONS)}")


def _positive(key: str, value: int | None) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value <= 0):
        raise ValueError(f"{key}={value!r}: must be a positive integer")


def checkpoint_for(files: CellFiles, cfg: RunConfig, mark: int | None) -> tuple[Path | None, int]:
    """The checkpoint a trained cell is evaluated from and its episodes: the one written when training first
    reached `mark` (None: the latest). An untrained policy has none: (None, 0)."""
    if not spec(cfg.algo.name).trained:
        if mark not in (None, 0):
            raise ValueError(f"mark={mark}: algo={cfg.algo.name} is not trained, it has only mark 0 (or none)")
        return None, 0
    if mark is None:
        ckpt = files.latest_checkpoint()
        if ckpt is None:
            raise ValueError(f"{files.root} has no checkpoint yet: train it first (checkpoints are written at "
                             f"scale.checkpoint_marks, at the end and when a run is stopped)")
    else:
        _positive("mark", mark)
        marks = sorted({*cfg.scale.checkpoint_marks, *(ep for ep, _ in files.checkpoint_files())})
        if mark not in marks:  # one round of num_envs later, a checkpoint holds another episode count than asked
            raise ValueError(f"cell {files.root} has no checkpoint at episode {mark}: its marks are "
                             f"{', '.join(map(str, marks)) or 'none'} (scale.checkpoint_marks and the checkpoints "
                             "on disk)")
        ckpt = files.checkpoint_at(mark, cfg.env.num_envs)
    return ckpt, checkpoint_episodes(ckpt)


def _from_summary(path: Path, summary: dict) -> Evaluation:
    audit = {k: (math.nan if v is None else float(v)) for k, v in summary["audit"].items()}
    return Evaluation(path, summary["mark"], summary["distribution"], summary["trajectories"], summary["metrics"],
                      audit, summary["checkpoint"])


def on_disk(out: Path, ckpt: Path | None, samples: int) -> Evaluation | None:
    """The evaluation written at `out`, if it is of this checkpoint's bytes and this many audit draws."""
    try:
        summary = json.loads((out / names.SUMMARY_FILE).read_text())
    except (OSError, ValueError):
        return None
    same = (summary.get("checkpoint_sha256") == (sha256_file(ckpt) if ckpt else None)
            and summary.get("audit_samples") == samples and (out / names.EVAL_FILE).exists())
    return _from_summary(out, summary) if same else None


def evaluate_cell(cell_dir: Path | str, *, mark: int | None = None, distribution: str = "train",
                  trajectories: int | None = None, samples: int | None = None, device: str = "cpu",
                  threads: int | str = "auto", force: bool = False) -> Evaluation:
    """The evaluation protocol on the cell's deterministic policy at `mark` (None: its latest checkpoint) on
    `trajectories` test trajectories (None: the cell's scale.eval_trajectories) of `distribution`, and the stability
    audit with `samples` draws (None: the cell's audit.samples); rows written beside the cell's, or read from there
    unless `force` (module docstring). `threads`: as the config key (auto: one thread below 1000
    trajectories and width 128, peglab.runtime.threads.cell_threads)."""
    _check_distribution(distribution)
    _positive("trajectories", trajectories)
    _positive("samples", samples)
    files = CellFiles(cell_dir)
    cfg = cell_config(files)
    ckpt, episodes = checkpoint_for(files, cfg, mark)
    n = trajectories or cfg.scale.eval_trajectories
    cfg = dataclasses.replace(
        cfg, scale=dataclasses.replace(cfg.scale, eval_trajectories=n, eval_distributions=[distribution]),
        audit=dataclasses.replace(cfg.audit, distributions=[distribution], samples=samples or cfg.audit.samples))
    dev = resolve_device(device)
    out = files.root / names.EVALUATIONS_DIR / f"{distribution}-ep{episodes}-n{n}"
    if not force and (found := on_disk(out, ckpt, cfg.audit.samples)) is not None:
        LOG.info(f"evaluation read, not redone (the same checkpoint, distribution, trajectories and audit draws): "
                 f"{out} (force=True / --force redoes it)")
        return found
    partial = out.with_name(out.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    horizon = cfg.env.test_horizon
    compiled = compiling.resolve(cfg.compile, episodes=0, trained=False, eval_steps=n * horizon)
    width = max(cfg.net.actor, cfg.net.critic)
    cell = cell_threads(threads, width=width, eval_trajectories=n)
    if dev.type == "cpu":  # the cost model is one CPU core's
        LOG.info(f"evaluating {files.root.name} at episode {episodes}: {n} test trajectories x {horizon} steps "
                 f"({'compiled' if compiled else 'eager'}, {cell.rollouts} thread{'s' * (cell.rollouts != 1)}) and "
                 f"{cfg.audit.samples} audit draws, expected ~"
                 f"{duration(evaluation_seconds(width, n, horizon, cfg.audit.samples, compiled))} on an idle core "
                 "(peglab.evaluation.costs)")
    t0 = time.perf_counter()
    with speedups.applied(cfg.speedups):  # the switches the cell ran with
        metrics = evaluate_policy(cfg, policy_at(cfg, ckpt, dev), dev, episodes,
                                  CellFiles(partial, task=cfg.env.name), cell, compile=compiled)
    audit = {r["metric"]: float(r["value"]) for r in CellFiles(partial, task=cfg.env.name).audit.read()}
    summary = {
        "cell_dir": str(files.root), "mark": episodes, "distribution": distribution, "trajectories": n,
        "audit_samples": cfg.audit.samples, "checkpoint": str(ckpt) if ckpt else None,
        "checkpoint_sha256": sha256_file(ckpt) if ckpt else None, "device": str(dev),
        "metrics": {k.split("/")[0]: v for k, v in metrics.items()},
        "audit": {k: (v if v == v else None) for k, v in audit.items()},  # JSON has no NaN
        "seconds": round(time.perf_counter() - t0, 1), "time": now(),
    }
    atomic_write(partial / names.SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)
    LOG.info(f"evaluation written: {out}")
    return _from_summary(out, summary)


def audit_cell(path: Path | str, *, mark: int | None = None, samples: int | None = None,
               distributions: list[str] | tuple[str, ...] = ("train",), device: str = "cpu"
               ) -> dict[str, dict[str, float]]:
    """The stability audit (docs/protocol.md) of a cell's policy at `mark` (None: its latest checkpoint) or of one
    checkpoint file; per distribution, each metric's fraction and the draws `n`. Writes nothing."""
    path = Path(path)
    for d in distributions:
        _check_distribution(d)
    _positive("samples", samples)
    if path.is_file():  # a checkpoint file: <cell>/checkpoints/ep...pt
        files = CellFiles(path.parent.parent)
        cfg = cell_config(files)
        ckpt = path
    else:
        files = CellFiles(path)
        cfg = cell_config(files)
        ckpt, _ = checkpoint_for(files, cfg, mark)
    if samples is not None:
        cfg = dataclasses.replace(cfg, audit=dataclasses.replace(cfg.audit, samples=samples))
    dev = resolve_device(device)
    out = {}
    with speedups.applied(cfg.speedups):  # the switches the cell ran with
        policy, bounds = mean_module(policy_at(cfg, ckpt, dev)), audit_bounds(cfg)
        results = {d: audit_policy(policy, cfg.env, cfg.audit, integral_input=cfg.algo.integral_input, bounds=bounds,
                                   distribution=d, seed=audit_seed(cfg, d), device=dev) for d in distributions}
    for dist, res in results.items():
        out[dist] = {m: res.fractions[m] for m in names.AUDIT_METRICS if m in res.fractions} | {"n": cfg.audit.samples}
    return out
