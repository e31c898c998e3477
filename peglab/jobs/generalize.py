"""Job `generalize` (the paper's V-E-2): a trained cell's policy at `scale.generalization_episode`, read from its
checkpoint (never retrained), evaluated and audited on the shifted distribution. The training cell is found by
identity (peglab.cells.identity): same overrides, same sweep folder. algo=pi (no checkpoint) is evaluated as built.
docs/protocol.md, "The tests", says what the test measures."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from peglab import names
from peglab.algos import spec
from peglab.cells.checkpoints import load_weights
from peglab.cells.identity import folder_name
from peglab.cells.store import CellFiles, config_diff, sha256_file
from peglab.config import RunConfig, to_dict
from peglab.evaluation.protocol import curve_rows, evaluate_policy, summarize
from peglab.learning.policy import build_actor
from peglab.runtime.logs import LOG
from peglab.runtime.threads import CellThreads


def training_cell_dir(cfg: RunConfig, over: dict[str, Any]) -> Path:
    """The folder of the training cell a generalize job reads: same identity, in the sweep folder."""
    parent = Path(cfg.out_dir) / cfg.name / cfg.scale.name
    return parent / folder_name(parent, {**to_dict(cfg), "job": names.JOB_CELL}, over)


def generalize(cfg: RunConfig, files: CellFiles, device: torch.device, threads: CellThreads,
                over: dict[str, Any], compiled: bool = False) -> dict[str, Any]:
    """The generalisation test (docs/protocol.md): a trained cell's policy at `scale.generalization_episode`, read from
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
        state = load_weights(actor, ckpt)
        files.write_provenance(source_checkpoint=str(ckpt), source_checkpoint_sha256=sha256_file(ckpt),
                               source_episodes=state["counters"]["episodes"])
        LOG.info(f"generalization: the policy of {source.root.name} at episode {state['counters']['episodes']} "
                 f"({ckpt.name}), on the shifted distribution")
    else:
        LOG.info(f"generalization: {cfg.algo.name} as built (not trained), on the shifted distribution")
    shifted = dataclasses.replace(cfg, scale=dataclasses.replace(cfg.scale, eval_distributions=["shifted"]),
                                  audit=dataclasses.replace(cfg.audit, distributions=["shifted"]))
    metrics = evaluate_policy(shifted, actor, device, mark, files, threads, compile=compiled)
    files.curve.append(curve_rows(metrics, 0, 0, mark))  # not trained here: the checkpoint's episodes only
    return summarize(cfg, files)
