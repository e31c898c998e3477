"""Re-auditing a cell in place (`peglab reaudit`, `Cell.reaudit`): today's stability audit, and its prediction of
each test trajectory, on the policies a cell already evaluated, without rolling anything out again.

A change of the audit is measured on the same policies: the cell's eval rows carry each test trajectory's (mu,
goal) beside what its rollout measured, so the prediction of each is recomputed from those alone (the rollout's
numbers, `final_error` and the rest, are kept as written; `final_x` / `final_z` stay empty where the rollout did
not keep them), and every audited (mark, distribution) is audited again on the same draws (`audit_seed`), and
summary.json's audit section rewritten from the new rows. The
policy of a mark is the checkpoint that evaluation read: the cell's own (`CellFiles.checkpoint_at`), a
generalization cell's source checkpoint (its sha256 checked), or the policy as built for an untrained one (PI).
The tables are rewritten atomically, the checksums in provenance.json renewed and the re-audit recorded there
(`reaudits`: time and the peglab checkout's git state). Only a done cell is re-audited, under its lock.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from peglab import names
from peglab.algos import spec
from peglab.cells.checkpoints import cell_config, policy_at
from peglab.cells.store import CellFiles, git_state, now, sha256_file
from peglab.config import RunConfig
from peglab.envs import task
from peglab.evaluation.protocol import audit_bounds, audit_seed, audit_summary, last_eval_mark, predict
from peglab.learning.policy import mean_module
from peglab.runtime import speedups
from peglab.runtime.device import resolve_device
from peglab.runtime.logs import LOG
from peglab.stability.audit import audit_policy
from peglab.stability.equilibrium import KINDS


def _checkpoint(files: CellFiles, cfg: RunConfig, mark: int) -> Path | None:
    """The checkpoint the evaluation at `mark` read (None: an untrained policy, evaluated as built)."""
    if not spec(cfg.algo.name).trained:
        return None
    prov = files.read_provenance()
    source = prov.get("source_checkpoint")
    if source is not None:  # a generalization cell: the training cell's checkpoint, never retrained
        path = Path(source)
        if not path.exists() or sha256_file(path) != prov.get("source_checkpoint_sha256"):
            raise ValueError(f"{files.root}: its source checkpoint {path} is missing or changed since it was "
                             "evaluated; re-audit the training cell's folder together with it, where it was made")
        return path
    return files.checkpoint_at(mark, cfg.env.num_envs)


def _predict(cfg: RunConfig, policy: torch.nn.Module, rows: list[dict[str, str]], device: torch.device) -> None:
    """Fill the prediction columns of these eval rows (one mark and distribution) from their own (mu, goal)."""
    eq = predict(cfg, policy, {k: torch.tensor([float(r[k]) for r in rows], device=device)
                               for k in (*task(cfg.env.name).params, *task(cfg.env.name).goals)})
    for r, err, kind, rho in zip(rows, eq.predicted_error.tolist(), eq.kind.tolist(), eq.rho.tolist(), strict=True):
        r[names.PRED_ERROR], r[names.PRED_KIND], r[names.PRED_RHO] = repr(err), KINDS[kind], repr(rho)


def reaudit_cell(cell_dir: Path | str, *, device: str = "cpu") -> dict[str, int]:
    """Re-audit one done cell in place (module docstring); returns how many eval rows and audit points it redid."""
    files = CellFiles(cell_dir)
    status, _ = files.status()
    if status != names.DONE:
        raise ValueError(f"{files.root} is {status}: only a done cell is re-audited (its tables are final)")
    cfg = cell_config(files)
    dev = resolve_device(device)
    git = git_state()  # the checkout as the audit starts (a commit made while it runs is not what ran)
    t0 = time.perf_counter()
    with files.lock(), speedups.applied(cfg.speedups):  # the switches the cell ran with
        evals, audits = files.eval.read(), files.audit.read()
        points = sorted({(int(r[names.EVAL_MARK]), r[names.DISTRIBUTION]) for r in evals + audits})
        new_audit: list[tuple] = []
        for mark in sorted({m for m, _ in points}):
            policy = mean_module(policy_at(cfg, _checkpoint(files, cfg, mark), dev))
            for dist in [d for m, d in points if m == mark]:
                rows = [r for r in evals if int(r[names.EVAL_MARK]) == mark and r[names.DISTRIBUTION] == dist]
                if rows:
                    _predict(cfg, policy, rows, dev)
                if any(int(r[names.EVAL_MARK]) == mark and r[names.DISTRIBUTION] == dist for r in audits):
                    res = audit_policy(policy, cfg.env, cfg.audit, integral_input=cfg.algo.integral_input,
                                       bounds=audit_bounds(cfg), distribution=dist, seed=audit_seed(cfg, dist),
                                       device=dev)
                    new_audit += [(mark, dist, m, res.fractions[m], res.n[m]) for m in names.AUDIT_METRICS
                                  if m in res.fractions]  # the task's own (the peg's: all)
        files.eval.rewrite(evals)
        audit_rows = [dict(zip(names.AUDIT_COLUMNS, map(str, row), strict=True)) for row in new_audit]
        files.audit.rewrite(audit_rows)
        # summary.json's audit is its last mark's rows: rewritten from them (the rest of it read back unchanged)
        files.write_summary({**files.read_summary(), "audit": audit_summary(audit_rows, last_eval_mark(evals))})
        prov = files.read_provenance()
        record = {"time": now(), "git": git, "seconds": round(time.perf_counter() - t0, 1)}
        files.write_provenance(checksums=files.checksums(), reaudits=[*prov.get("reaudits", []), record])
    LOG.info(f"re-audited {files.root}: {len(evals)} eval rows, {len(points)} audit points in "
             f"{time.perf_counter() - t0:.1f} s")
    return {"eval_rows": len(evals), "points": len(points)}
