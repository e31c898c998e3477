"""A cell's jobs and the one function that runs any of them on a cell folder.

    job=cell        train with PPO (peglab.jobs.train), or evaluate an untrained policy (the PI baseline)
    job=generalize  evaluate a trained cell's checkpoint on the shifted distribution (peglab.jobs.generalize)
    job=landscape   the PI force-gain grid of Fig. 1(a), no cell folder of its own (peglab.jobs.landscape)

`run_group` (peglab.jobs.group) owns the folders of a replicate group (`seed=[0,1,2]`: every seed's cell trained in
one process; `run_cell` is a group of one): config.yaml (or the refusal of a changed config), the locks,
provenance.json, the done marker written last, and the status a failure or an interruption leaves. The jobs only
compute and write rows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from peglab import names
from peglab.config import Job, RunConfig, group_seeds, solo
from peglab.evaluation.protocol import format_summary
from peglab.jobs.group import run_cell, run_group

__all__ = ["run_cell", "run_group", "run_job"]


def run_job(cfg: RunConfig, folder: Path, *, parallel_cells: int = 1, identity: dict[str, Any] | None = None,
            cell_dirs: list[Path] | None = None) -> str:
    """Run the job `cfg.job` names in `folder`; return the lines to print. A replicate group (`seed` a list) writes
    seed k's cell into `cell_dirs[k]` (the CLI names them; `folder` then holds only the group's log)."""
    if cfg.job == Job.landscape:  # its figure is the aggregator's (the CLI draws it: peglab.cli.main)
        from peglab.jobs.landscape import run_landscape

        run_landscape(cfg, folder, parallel_cells=parallel_cells)
        return f"peglab: landscape done: {folder / names.LANDSCAPE_FILE}"
    seeds = group_seeds(cfg)
    if cell_dirs is None:
        if isinstance(cfg.seed, list):
            raise ValueError("a replicate group (seed=[...]) needs one cell folder per seed")
        cell_dirs = [folder]
    summaries = run_group([solo(cfg, s) for s in seeds], cell_dirs, parallel_cells=parallel_cells,
                          identity=identity)
    return "\n".join(format_summary(s) for s in summaries if s is not None)
