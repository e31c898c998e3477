"""The Python API (`import peglab`): compose a config, run a cell as the command line would, and read, evaluate and
audit any cell folder. Beside the command line, the other front door: it composes with Hydra (peglab.cli.compose)
and hands typed configs and paths to the same jobs.

    cfg = peglab.compose(["algo=cppo"])            # RunConfig, validated
    cells = peglab.run(["algo=cppo", "seed=[0,1]"]) # [Cell, Cell]: trained, evaluated, written
    cell = peglab.load_cell("outputs/default/tiny/cppo-net32c32-seed0")
    cell.tables()["eval"]; cell.evaluate(distribution="shifted"); cell.audit(samples=2000); cell.policy()
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import Any

from peglab import names
from peglab.config import RunConfig

__all__ = ["Cell", "compose", "load_cell", "run"]


def compose(overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """The validated config the command line would run with these overrides (ValueError naming the key if not)."""
    from peglab.cli.compose import compose as _compose

    return _compose(list(overrides))


def run(overrides: list[str] | tuple[str, ...] = (), *, log: bool = True) -> list[Cell]:
    """Train and evaluate the cell these overrides name, in the folder the command line would use (resuming it,
    or returning it at once when it is done), and return it: one Cell per seed (`seed=[0,1]`: a replicate group,
    trained side by side). `log`: print its progress lines to stderr when nothing else configured logging.
    One job per call: for a sweep, loop over the overrides (or use the command line's `-m`)."""
    from peglab.cli.compose import cell_identity, compose_job
    from peglab.cli.folders import group_cell_dirs
    from peglab.config import Job
    from peglab.jobs import run_job
    from peglab.runtime.logs import set_cell

    job = compose_job(overrides)
    run_cfg, config, choices, folder = job.config, job.resolved, job.choices, job.run_dir
    if run_cfg.job == Job.landscape:
        raise ValueError("job=landscape: peglab.run runs cells; draw the landscape with `peglab experiment=landscape`")
    over = cell_identity(config, choices)
    cell_dirs = group_cell_dirs(config, over)  # a replicate group: each seed's cell (else None)
    dirs = cell_dirs or [folder]
    with _logging(dirs, console=log):
        set_cell(folder.name)
        for line in run_job(run_cfg, folder, identity=over, cell_dirs=cell_dirs).splitlines():
            logging.getLogger("peglab").info(line)
    return [Cell(d) for d in dirs]


@contextlib.contextmanager
def _logging(cell_dirs: list[Path], console: bool):
    """The cell's lines to each cell folder's peglab.log (as the command line's), and to stderr when `console`
    and the peglab logger has nowhere else to go."""
    from peglab.runtime.logs import CellFilter, cell_log_files

    logger = logging.getLogger("peglab")
    fmt = logging.Formatter("[%(asctime)s][%(cell)s][%(levelname)s] %(message)s")
    stream = (logging.StreamHandler() if console and not logger.handlers and not logging.getLogger().handlers
              else None)
    level = logger.level
    if stream is not None:
        stream.setFormatter(fmt)
        stream.addFilter(CellFilter())
        logger.addHandler(stream)
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        with cell_log_files(cell_dirs, logger, fmt, [CellFilter()]):
            yield
    finally:
        logger.setLevel(level)
        if stream is not None:
            logger.removeHandler(stream)
            stream.close()


def load_cell(path: Path | str) -> Cell:
    """The cell in folder `path` (finished, running, stopped or failed); ValueError if it holds no cell."""
    return Cell(path)


class Cell:
    """A cell folder: its config, status, tables and checkpoints; its policy evaluated or audited at any mark.

    Reading never writes; `evaluate` writes its rows under `<cell>/evaluations/` only (peglab.jobs.evaluate)."""

    def __init__(self, path: Path | str):
        from peglab.cells.checkpoints import cell_config
        from peglab.cells.store import CellFiles

        self.path = Path(path)
        self._files = CellFiles(self.path)
        self.config: RunConfig = cell_config(self._files)

    def __repr__(self) -> str:
        return f"Cell({str(self.path)!r}, status={self.status!r}, marks={self.marks})"

    @property
    def status(self) -> str:
        """done | running | interrupted | failed | pending (peglab.cells.store.CellFiles.status)."""
        return self._files.status()[0]

    @property
    def marks(self) -> list[int]:
        """The training episodes of the checkpoints on disk, in order ([] for an untrained policy)."""
        return [ep for ep, _ in self._files.checkpoint_files()]

    def summary(self) -> dict[str, Any] | None:
        """summary.json of a finished cell (None until it is done)."""
        return self._files.read_summary() if self._files.summary.exists() else None

    def tables(self) -> dict[str, Any]:
        """The cell's own tables as pandas DataFrames: `curve` (training curve, tidy), `eval` (one row per test
        trajectory and mark), `audit` (fractions per mark); an empty frame with the columns for one not written."""
        import pandas as pd

        out = {}
        for key, table in (("curve", self._files.curve), ("eval", self._files.eval), ("audit", self._files.audit)):
            out[key] = (pd.read_csv(table.path) if table.path.exists() and table.path.stat().st_size
                        else pd.DataFrame(columns=list(table.columns)))
        return out

    def policy(self, mark: int | None = None, *, deterministic: bool = True, device: str = "cpu"):
        """The policy at checkpoint `mark` (None: the latest; the PI baseline: as built). deterministic: the mean
        action as an `nn.Module` of the error (and, with the integral input, its integral) tensors; else the
        TorchRL actor that samples the exploration noise."""
        from peglab.cells.checkpoints import policy_at
        from peglab.jobs.evaluate import checkpoint_for
        from peglab.learning.policy import mean_module
        from peglab.runtime.device import resolve_device

        ckpt, _ = checkpoint_for(self._files, self.config, mark)
        actor = policy_at(self.config, ckpt, resolve_device(device))
        return mean_module(actor) if deterministic else actor

    def evaluate(self, trajectories: int | None = None, distribution: str = "train", mark: int | None = None, *,
                 samples: int | None = None, device: str = "cpu", force: bool = False, log: bool = True):
        """The evaluation protocol at checkpoint `mark` (None: the latest) on `trajectories` test trajectories
        (None: the cell's scale.eval_trajectories) of `distribution` (train | shifted), and the audit with `samples`
        draws: an `Evaluation` (.metrics, .audit, .rows, .path), its rows written under `<cell>/evaluations/`; one
        already there of the same checkpoint, size and draws is read instead (`force`: redo it). `log`: print its
        cost estimate and progress to stderr when nothing else configured logging."""
        from peglab.jobs.evaluate import evaluate_cell

        with _logging([], console=log):
            return evaluate_cell(self.path, mark=mark, distribution=distribution, trajectories=trajectories,
                                 samples=samples, device=device, force=force)

    def audit(self, samples: int | None = None, distribution: str = "train", mark: int | None = None, *,
              device: str = "cpu") -> dict[str, float]:
        """The stability audit's fractions at checkpoint `mark` (None: the latest) on `distribution`, with
        `samples` draws (None: the cell's audit.samples); `n` the draws. Writes nothing."""
        from peglab.jobs.evaluate import audit_cell

        return audit_cell(self.path, mark=mark, samples=samples, distributions=[distribution], device=device)[
            distribution]

    def reaudit(self, *, device: str = "cpu") -> dict[str, int]:
        """Today's stability audit and per-trajectory predictions at the marks this done cell was evaluated at,
        written into its own tables (its rollouts' numbers kept; peglab.jobs.reaudit). Returns the counts redone."""
        from peglab.jobs.reaudit import reaudit_cell

        return reaudit_cell(self.path, device=device)

    def evaluations(self) -> list[dict[str, Any]]:
        """The summaries of the evaluations written under `<cell>/evaluations/` so far, each with `path`: the folder
        of its rows (eval.csv, audit.csv)."""
        import json

        folder = self.path / names.EVALUATIONS_DIR
        return [json.loads(p.read_text()) | {"path": p.parent} for p in sorted(folder.glob(f"*/{names.SUMMARY_FILE}"))
                if not p.parent.name.endswith(".partial")]
