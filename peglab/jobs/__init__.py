"""A cell's jobs and the one function that runs any of them on a cell folder.

    job=cell        train with PPO (peglab.jobs.train), or evaluate an untrained policy (the PI baseline)
    job=generalize  evaluate a trained cell's checkpoint on the shifted distribution (peglab.jobs.generalize)
    job=landscape   the PI force-gain grid of Fig. 1(a), no cell folder of its own (peglab.jobs.landscape)

`run_cell` owns the folder: config.yaml (or the refusal of a changed config), the lock, provenance.json, the done
marker written last, and the status a failure or an interruption leaves. The jobs only compute and write rows.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from peglab import names
from peglab.algos import spec
from peglab.config import Job, RunConfig, to_dict
from peglab.device import resolve_device
from peglab.interrupts import CellInterrupted, StopRequests
from peglab.jobs.generalize import generalize
from peglab.jobs.train import CellEvent, evaluate_only, train_cell
from peglab.logs import LOG
from peglab.protocol import format_summary
from peglab.store import CellFiles
from peglab.threads import cell_threads, torch_threads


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
                    summary = generalize(cfg, files, device, threads, identity)
                elif not spec(cfg.algo.name).trained:
                    summary = evaluate_only(cfg, files, device, threads)
                else:
                    summary = train_cell(cfg, files, device, threads, callback, stop)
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


def run_job(cfg: RunConfig, folder: Path, *, parallel_cells: int = 1, identity: dict[str, Any] | None = None) -> str:
    """Run the job `cfg.job` names in `folder`; return the lines to print."""
    if cfg.job == Job.landscape:
        from peglab.aggregate.landscape import landscape_figure
        from peglab.jobs.landscape import run_landscape

        run_landscape(cfg, folder, parallel_cells=parallel_cells)
        written = landscape_figure(folder, dt=cfg.env.dt)
        return "peglab: landscape done:\n" + "\n".join(f"  {p}" for p in written)
    return format_summary(run_cell(cfg, folder, parallel_cells=parallel_cells, identity=identity))
