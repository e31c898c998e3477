"""Optional mirrors of the training curve through TorchRL's loggers (`logger=csv|tensorboard|wandb`).

The cell files stay the source of truth; a mirror only copies curve rows for live viewing. A logger whose
package is missing fails before any work with the command that installs it.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable, Sequence
from pathlib import Path

from peglab import names

NEEDS = {"tensorboard": ("tensorboard", "tensorboard"), "wandb": ("wandb", "wandb")}  # logger: (module, extra)


def check_logger(kind: str) -> None:
    """Raise a clear error if `logger=kind` needs a package that is not installed."""
    if kind in NEEDS:
        module, extra = NEEDS[kind]
        if importlib.util.find_spec(module) is None:
            raise ValueError(f"config key 'logger' = {str(kind)!r} needs the '{module}' package, which is not "
                             f"installed: pip install 'peglab[{extra}]' (or use logger=csv or logger=none)")


class Mirror:
    """Forwards curve rows (iteration, frames, episodes, metric, value) to a TorchRL logger, keyed by frames: one
    step per collector batch, so a batch's training return goes as its mean and spread (the per-episode rows, which
    share the batch's frame, stay in curve.csv only)."""

    def __init__(self, logger=None):
        self.logger = logger

    def log(self, rows: Iterable[Sequence]) -> None:
        if self.logger is None:
            return
        for _, frames, _, metric, value in rows:
            if metric == names.TRAIN_RETURN:
                continue
            self.logger.log_scalar(metric, float(value), step=int(frames))

    def close(self) -> None:
        exp = getattr(self.logger, "experiment", None)
        for method in ("close", "finish"):  # tensorboard's SummaryWriter closes, a wandb run finishes
            if callable(getattr(exp, method, None)):
                getattr(exp, method)()
                return


def _flat(config: dict) -> dict:
    """{"algo": {"lr": 1e-4}} -> {"algo.lr": 1e-4}; lists as strings (TensorBoard's hparams take scalars)."""
    from peglab.cells.identity import flatten

    return {k: v if isinstance(v, (int, float, str, bool)) else str(v) for k, v in flatten(config).items()}


def _cut_csv_scalars(folder: Path, frames: int) -> None:
    """TorchRL's CSV logger appends to `<metric>.csv` (step,value lines): on a resume, drop the steps after the
    checkpoint the run resumes from, which the resumed run writes again."""
    from peglab.cells.store import atomic_write

    for path in sorted(folder.glob("*.csv")) if folder.is_dir() else []:
        kept = [ln for ln in path.read_text().splitlines() if ln and int(ln.split(",", 1)[0]) <= frames]
        atomic_write(path, "".join(ln + "\n" for ln in kept))


def make_mirror(kind: str, cell_dir: Path, config: dict | None = None, resume_frames: int | None = None) -> Mirror:
    """A TorchRL logger under `<cell>/logs/<kind>`, the resolved `config` logged as its hyperparameters.

    `resume_frames`: the run resumes from a checkpoint at this many frames; the steps after it, mirrored by the run
    that was interrupted, are dropped (csv: cut from the files; tensorboard: SummaryWriter's purge_step) so no step
    appears twice. wandb (offline) starts a new run per process: each run's steps are unique."""
    check_logger(kind)
    if kind == "none":
        return Mirror()
    from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

    log_dir = cell_dir / "logs"
    if kind == "csv":
        if resume_frames is not None:
            _cut_csv_scalars(log_dir / kind / "scalars", resume_frames)
        logger = CSVLogger(exp_name=kind, log_dir=str(log_dir))
    elif kind == "tensorboard":
        class _Tensorboard(TensorboardLogger):  # TorchRL's hook for the experiment it creates: add purge_step
            def _create_experiment(self):
                from torch.utils.tensorboard import SummaryWriter

                purge = None if resume_frames is None else resume_frames + 1
                return SummaryWriter(log_dir=str(Path(self.log_dir) / self.exp_name), purge_step=purge)

        logger = _Tensorboard(exp_name=kind, log_dir=str(log_dir))
    else:
        logger = WandbLogger(exp_name=cell_dir.name, offline=True, save_dir=str(log_dir), project="peglab")
    if config is not None and resume_frames is None:  # logged once, by the run that starts the cell
        logger.log_hparams(_flat(config))
    return Mirror(logger)
