"""Checkpoints: reading a cell's policy back (the config a cell folder holds, a checkpoint's weights loaded into an
actor: the one way `peglab audit`, `peglab knobs` and the generalisation job get a trained policy), and the
training state a group saves and resumes from (its format version, the counters, the latest checkpoint every seed
holds, each seed's Adam state stacked into the group's and sliced back out)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml

from peglab import names
from peglab.cells.store import CellFiles
from peglab.config import RunConfig
from peglab.learning.policy import build_actor
from peglab.runtime.logs import LOG
from peglab.schema.validation import from_dict


def cell_config(files: CellFiles) -> RunConfig:
    """The validated config of a cell folder (ValueError naming the folder when it holds none)."""
    if not files.config.exists():
        raise ValueError(f"{files.root} is not a cell folder (it has no {names.CONFIG_FILE})")
    return from_dict(yaml.safe_load(files.config.read_text()))


def load_weights(actor: torch.nn.Module, checkpoint: Path) -> dict[str, Any]:
    """Load a checkpoint's actor weights into `actor` (in place); return the whole checkpoint state (counters...)."""
    state = CellFiles.load_checkpoint(checkpoint)
    actor.load_state_dict(state["actor"])
    return state


def policy_at(cfg: RunConfig, checkpoint: Path | None, device: torch.device) -> torch.nn.Module:
    """The actor `cfg` builds, with a checkpoint's weights (None: as built, e.g. the PI baseline)."""
    actor = build_actor(cfg, device)
    if checkpoint is not None:
        load_weights(actor, checkpoint)
    return actor


# ------------------------------------------------------------------------------------------------ training state
CHECKPOINT_VERSION = 2  # 2: per-seed generators (replicate groups)


@dataclass
class Counters:
    iteration: int = 0  # collected batches
    frames: int = 0  # environment steps per seed (all of its envs together)
    episodes: int = 0  # finished training trajectories per seed


def common_checkpoint(files: list[CellFiles]) -> str | None:
    """The latest checkpoint every one of these cells holds (its file name), None if they share none.

    A group resumes together from it: a kill between two seeds' checkpoint writes leaves one seed a checkpoint
    ahead, and that seed is cut back to the common one, so every seed's run continues exactly as one group."""
    shared = None
    for f in files:
        have = {p.name for _, p in f.checkpoint_files()}
        shared = have if shared is None else shared & have
    return max(shared) if shared else None


def fresh_or_resumed(files: CellFiles, checkpoint: str | None) -> dict[str, Any] | None:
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


def stack_adam(states: list[dict[str, Any]]) -> dict[str, Any]:
    """One Adam state for the group from each seed's solo Adam state (elementwise: the stack is exact)."""
    first = states[0]
    stacked = {}
    for j, entry in first["state"].items():
        stacked[j] = {"step": entry["step"].clone(),
                      **{k: torch.stack([s["state"][j][k] for s in states]) for k in entry if k != "step"}}
    return {"state": stacked, "param_groups": first["param_groups"]}


def solo_adam(sd: dict[str, Any], i: int) -> dict[str, Any]:
    """Seed i's slice of the group's Adam state dict `sd`: what a lone cell's Adam would hold."""
    return {"state": {j: {k: (v.clone() if k == "step" else v[i].clone()) for k, v in entry.items()}
                      for j, entry in sd["state"].items()},
            "param_groups": sd["param_groups"]}
