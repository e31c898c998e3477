"""Reading a cell's policy back: the config a cell folder holds, a checkpoint's weights loaded into an actor. The
one way `peglab audit`, `peglab knobs` and the generalisation job get a trained policy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import yaml

from peglab import names
from peglab.config import RunConfig
from peglab.policy import build_actor
from peglab.store import CellFiles
from peglab.validation import from_dict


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
