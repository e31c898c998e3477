"""A replicate group's folders, run in one process: `run_group` (and `run_cell`, a group of one).

It owns each cell's config.yaml (or the refusal of a changed config), the locks, provenance.json, the done marker
written last, and the status a failure or an interruption leaves; the jobs it calls (peglab.jobs.train,
peglab.jobs.generalize) only compute and write rows.
"""

from __future__ import annotations

import contextlib
import signal
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from peglab import names
from peglab.algos import spec
from peglab.cells.store import CellBusy, CellFiles
from peglab.config import Job, RunConfig, to_dict
from peglab.jobs.generalize import generalize
from peglab.jobs.health import TrainingHealthError
from peglab.jobs.train import CellEvent, evaluate_only, train_group
from peglab.runtime import compiling, interrupts, speedups
from peglab.runtime.device import resolve_device
from peglab.runtime.interrupts import CellInterrupted, StopRequests
from peglab.runtime.logs import LOG
from peglab.runtime.threads import cell_threads, torch_threads


def run_cell(cfg: RunConfig, cell_dir: Path | str, *, callback: Callable[[CellEvent], None] | None = None,
             parallel_cells: int = 1, identity: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train, evaluate and write one cell (`cfg.seed` one seed) into `cell_dir`: a group of one (`run_group`)."""
    return run_group([cfg], [cell_dir], callback=callback, parallel_cells=parallel_cells, identity=identity)[0]


def _refuse_after_a_stop() -> None:
    """A sweep's process that was asked to stop (during an earlier cell, or between cells) starts no other."""
    if (signum := interrupts.requested()) is not None:
        raise CellInterrupted(signum, f"not started: this process was asked to stop ({signal.Signals(signum).name}) "
                              "before it began; rerun to run it")


def run_group(cfgs: list[RunConfig], cell_dirs: list[Path | str], *,
              callback: Callable[[CellEvent], None] | None = None, parallel_cells: int = 1,
              identity: dict[str, Any] | None = None) -> list[dict[str, Any] | None]:
    """Train, evaluate and write a replicate group: seed k's cell (`cfgs[k]`, equal but for `seed`) into
    `cell_dirs[k]`, all in one process (peglab.learning.replicas); each resumes from its latest checkpoint if it has
    one.

    `parallel_cells`: how many jobs run at once on this machine (the CLI reads it from the Hydra launcher); with
    `threads=auto` it sets this job's share of the cores (peglab.runtime.threads). `identity`: the overrides that name
    the cells (peglab.cells.identity; the CLI computes them), recorded in provenance.json with the group's seeds, and
    used to find a generalize job's training cell. Every cell's lock is held while the group runs; a cell already done
    is not rerun, one that another live process runs is left to it (CellBusy if that is every cell); the others
    train as one group from the latest checkpoint they all hold (peglab.cells.checkpoints.common_checkpoint). A seed
    that fails (non-finite numbers) is marked failed and the others go on; the group then raises
    TrainingHealthError.
    Returns each cell's summary (also written to its summary.json), None for a failed or busy one. A process
    asked to stop before it began runs nothing (CellInterrupted: peglab.runtime.interrupts)."""
    _refuse_after_a_stop()
    identity = dict(identity or {})
    files = [CellFiles(d) for d in cell_dirs]
    seeds = [c.seed for c in cfgs]
    device = resolve_device(cfgs[0].device)
    threads = cell_threads(cfgs[0].threads, width=max(cfgs[0].net.actor, cfgs[0].net.critic),
                           parallel_cells=parallel_cells, eval_trajectories=cfgs[0].scale.eval_trajectories)
    compiled = compiling.resolve(cfgs[0].compile, episodes=cfgs[0].scale.episodes,
                                 trained=spec(cfgs[0].algo.name).trained and cfgs[0].job == Job.cell,
                                 eval_steps=cfgs[0].scale.eval_trajectories * cfgs[0].env.test_horizon)
    for c, f in zip(cfgs, files, strict=True):
        f.prepare(to_dict(c), restart=c.restart)
    results: list[dict[str, Any] | None] = [None] * len(cfgs)
    failures: list[str] = []
    with contextlib.ExitStack() as locks:
        pending = []
        busy = []
        for i, f in enumerate(files):
            try:
                locks.enter_context(f.lock())  # raises CellBusy if another live process runs this cell
            except CellBusy as exc:
                busy.append(exc)
                LOG.warning(f"peglab: {exc}: left to it")
                continue
            if f.done.exists():
                LOG.info(f"cell {f.root} is done already: not rerun")
                results[i] = f.read_summary()
            else:
                pending.append(i)
        if busy and len(busy) == len(files):
            raise busy[0]
        for i in pending:
            files[i].start(str(device), threads=cfgs[i].threads, parallel_cells=parallel_cells,
                           torch_threads={"train": threads.train, "evaluate": threads.evaluate,
                                          "rollout": threads.rollout},
                           compile=cfgs[i].compile, compiled=compiled,
                           speedups_off=speedups.off(cfgs[i].speedups))
            files[i].write_provenance(identity=identity, group=seeds)
        unfinished = set(pending)

        def on_failed(i: int, message: str) -> None:
            LOG.error(f"peglab: cell failed: {files[i].root}: {message}; the group goes on")
            files[i].finish(names.FAILED, message)
            unfinished.discard(i)
            failures.append(f"{files[i].root.name}: {message}")

        try:
            with StopRequests() as stop, torch_threads(threads.train), speedups.applied(cfgs[0].speedups):
                for part in _parts(cfgs, pending):
                    summaries = _run_part([cfgs[i] for i in part], [files[i] for i in part], device, threads,
                                          callback, stop, identity,
                                          lambda j, msg, part=part: on_failed(part[j], msg), compiled)
                    for i, summary in zip(part, summaries, strict=True):
                        if summary is not None:
                            files[i].mark_done(summary)
                            results[i] = summary
                            unfinished.discard(i)
        except CellInterrupted as exc:
            for i in unfinished:
                files[i].finish(names.INTERRUPTED, str(exc))
            raise
        except KeyboardInterrupt:
            for i in unfinished:
                files[i].finish(names.INTERRUPTED,
                                "interrupted (KeyboardInterrupt) before a checkpoint could be written")
            raise
        except BaseException as exc:
            for i in unfinished:
                files[i].finish(names.FAILED, "".join(traceback.format_exception(exc)))
            raise
    if failures:
        raise TrainingHealthError("; ".join(failures))
    return results


def _parts(cfgs: list[RunConfig], pending: list[int]) -> list[list[int]]:
    """How the pending seeds run: one group for training and for the untrained baseline (one batched evaluation),
    one at a time for a generalize job (each reads its own checkpoint)."""
    if not pending:
        return []
    if cfgs[0].job == Job.generalize:
        return [[i] for i in pending]
    return [pending]


def _run_part(cfgs, files, device, threads, callback, stop, identity, on_failed, compiled
              ) -> list[dict[str, Any] | None]:
    if cfgs[0].job == Job.generalize:  # evaluation of a checkpoint: one seed at a time
        return [generalize(c, f, device, threads, identity, compiled) for c, f in zip(cfgs, files, strict=True)]
    if not spec(cfgs[0].algo.name).trained:
        return evaluate_only(cfgs, files, device, threads, compiled)
    return train_group(cfgs, files, device, threads, callback, stop, on_failed, compiled=compiled)
