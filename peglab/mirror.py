"""Optional mirrors of the training curve through TorchRL's loggers (`logger=csv|tensorboard|wandb`).

The cell files stay the source of truth; a mirror only copies curve rows for live viewing. A logger whose
package is missing fails before any work with the command that installs it.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable, Sequence
from pathlib import Path

NEEDS = {"tensorboard": ("tensorboard", "tensorboard"), "wandb": ("wandb", "wandb")}  # logger: (module, extra)


def check_logger(kind: str) -> None:
    """Raise a clear error if `logger=kind` needs a package that is not installed."""
    if kind in NEEDS:
        module, extra = NEEDS[kind]
        if importlib.util.find_spec(module) is None:
            raise ValueError(f"config key 'logger' = {kind!r} needs the '{module}' package, which is not "
                             f"installed: pip install 'peglab[{extra}]' (or use logger=csv or logger=none)")


class Mirror:
    """Forwards curve rows (iteration, frames, episodes, metric, value) to a TorchRL logger, keyed by frames."""

    def __init__(self, logger=None):
        self.logger = logger

    def log(self, rows: Iterable[Sequence]) -> None:
        if self.logger is None:
            return
        for _, frames, _, metric, value in rows:
            self.logger.log_scalar(metric, float(value), step=int(frames))

    def close(self) -> None:
        exp = getattr(self.logger, "experiment", None)
        for method in ("close", "finish"):  # tensorboard's SummaryWriter closes, a wandb run finishes
            if callable(getattr(exp, method, None)):
                getattr(exp, method)()
                return


def make_mirror(kind: str, cell_dir: Path) -> Mirror:
    check_logger(kind)
    if kind == "none":
        return Mirror()
    from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

    log_dir = cell_dir / "logs"
    if kind == "csv":
        return Mirror(CSVLogger(exp_name=kind, log_dir=str(log_dir)))
    if kind == "tensorboard":
        return Mirror(TensorboardLogger(exp_name=kind, log_dir=str(log_dir)))
    return Mirror(WandbLogger(exp_name=cell_dir.name, offline=True, save_dir=str(log_dir), project="peglab"))
