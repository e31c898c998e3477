"""The `peglab` command: a subcommand by name, else one cell or a sweep through Hydra (`_hydra_main`)."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from peglab import names
from peglab.cli import sweep
from peglab.cli.compose import (
    MULTIRUN_FLAGS,
    cell_identity,
    flags_first,
    quote_numeric_choices,
    to_run_config,
)
from peglab.cli.errors import one_line, section_error
from peglab.cli.folders import _remove_hydra_leftovers, group_cell_dirs
from peglab.cli.help import HELP_FLAGS
from peglab.cli.launcher import _in_multirun, parallel_cells
from peglab.config import Job
from peglab.locations import CONF_DIR
from peglab.runtime import interrupts
from peglab.runtime.logs import LOG, set_cell


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    """One cell. In a sweep a failing cell is reported and the sweep goes on (the status table says what failed).
    Under an optimising sweeper (not Hydra's basic one: `hydra/sweeper=optuna`) it returns the cell's `objective`
    (peglab.cells.objective; NaN where the cell has none, which Optuna records as a failed trial)."""
    from peglab.cells.store import CellBusy

    cell_dir = Path(HydraConfig.get().runtime.output_dir)
    set_cell(cell_dir.name if cell_dir.parent.name != names.GENERALIZATION_DIR
             else f"{names.GENERALIZATION_DIR}/{cell_dir.name}")
    if _in_multirun():
        interrupts.record_stops()  # between this sweep's cells a stop is remembered: the next cell does not start
    try:
        run_cfg = to_run_config(cfg, HydraConfig.get().runtime.choices)
        from peglab.jobs import run_job  # here, so that --help and config errors stay fast

        try:
            config = OmegaConf.to_container(cfg, resolve=True)
            over = cell_identity(config, HydraConfig.get().runtime.choices)
            cell_dirs = group_cell_dirs(config, over)  # a replicate group: each seed's cell (else None)
            with _cell_logs(cell_dirs or []):
                LOG.info(run_job(run_cfg, cell_dir, parallel_cells=parallel_cells(), identity=over,
                                 cell_dirs=cell_dirs))
            if _optimising():
                from peglab.cells import objective

                value = objective.value([Path(d) for d in cell_dirs or [cell_dir]], run_cfg.objective)
                LOG.info(f"objective {run_cfg.objective} = {value:.6g} (returned to the sweeper)")
                return value
            if run_cfg.job == Job.landscape:  # the grid's figure: the aggregator draws it from the points
                from peglab.aggregate.landscape import landscape_figure

                LOG.info("\n".join(f"  {p}" for p in landscape_figure(cell_dir, dt=run_cfg.env.dt)))
        except interrupts.CellInterrupted as exc:
            LOG.warning(f"peglab: {exc}")
            if not _in_multirun():
                sys.exit(128 + exc.signum)
            # a multirun's cell returns: an exiting worker would make joblib kill its siblings mid-checkpoint
    except CellBusy as exc:
        LOG.warning(f"peglab: {exc}")
    except ValueError as exc:
        logging.shutdown()  # close peglab.log before the refused cell's folder is removed
        _remove_hydra_leftovers(cell_dir, Path(str(cfg.out_dir)))
        print(f"peglab: error: {exc}", file=sys.stderr)
        if not _in_multirun():
            sys.exit(2)
    except Exception as exc:
        if not _in_multirun():
            raise
        LOG.error(f"peglab: cell failed: {cell_dir}: {type(exc).__name__}: {exc} (traceback in "
                  f"{cell_dir / names.PROVENANCE_FILE}); the sweep goes on", exc_info=exc)


def _optimising() -> bool:
    """Whether this job runs under a sweeper that reads the task's return (any but Hydra's basic one)."""
    return _in_multirun() and sweep.chooses_its_jobs(HydraConfig.get().sweeper.get("_target_"))


def _cell_logs(cell_dirs: list[Path]):
    """A replicate group's log lines also go to each seed's own `peglab.log` (Hydra's file handler writes the
    group folder's), so that every cell folder holds the same files as a lone cell's."""
    from peglab.runtime.logs import cell_log_files

    source = next((h for h in logging.getLogger().handlers if isinstance(h, logging.FileHandler)), None)
    return cell_log_files(cell_dirs, logging.getLogger(), source.formatter if source else None,
                          source.filters if source else ())


def _print_help(argv: list[str]) -> int:
    """`peglab --help [group=option ...]` (peglab.cli.help): the groups, the keys with their YAML comments, the
    subcommands and examples, read from conf/ before Hydra composes anything; `--hydra-help` stays Hydra's."""
    from peglab.cli.help import render

    try:
        text = render(argv, SUBCOMMANDS)
    except ValueError as exc:
        print(f"peglab: error: {exc}", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:  # `peglab --help | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


SUBCOMMANDS = {  # name: (module, function taking argv and returning the exit status, one line of help)
    "aggregate": ("peglab.aggregate.__main__", "main", "reduce a folder of cells to tables, figures and a report"),
    "status": ("peglab.cli.sweep", "status_main", "where each cell of every sweep at or below a folder stands"),
    "evaluate": ("peglab.cli.evaluate", "main", "the evaluation protocol on a cell's checkpoint (any distribution, "
                 "any size); rows beside the cell's"),
    "audit": ("peglab.cli.audit", "main", "the stability audit of a cell or a checkpoint"),
    "reaudit": ("peglab.cli.reaudit", "main", "today's audit and per-trajectory predictions on done cells' own "
                "marks, in place (no rollout)"),
    "returns": ("peglab.cli.returns", "main", "each cell's return taken apart (error and action change, transient "
                "and steady, settling times), with a figure"),
    "knobs": ("peglab.cli.knobs", "main", "each trained policy's gains and biases at every checkpoint mark"),
    "policies": ("peglab.cli.policies", "main", "every trained cell's policy weights at its marks (weights only), "
                 "as cell folders evaluate and audit read"),
    "reproduce": ("peglab.cli.reproduce", "main", "every preset of the paper, then the report (make reproduce-paper)"),
}


def entry(argv: list[str] | None = None) -> None:
    """The `peglab` command: a subcommand by name, else one cell or a sweep through Hydra."""
    import importlib

    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in SUBCOMMANDS:
        module, func, _ = SUBCOMMANDS[argv[0]]
        sys.exit(getattr(importlib.import_module(module), func)(argv[1:]))
    if argv and argv[0] in ("help", "--commands"):
        print("peglab [overrides]           one cell (-m: a sweep); peglab --help: the groups, every key, examples")
        for name, (_, _, text) in SUBCOMMANDS.items():
            print(f"peglab {name:<21} {text}")
        return
    sys.argv[1:] = argv
    main()


def main() -> None:
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if any(a in HELP_FLAGS for a in sys.argv[1:]):  # ours, not Hydra's: see peglab/cli/help.py
        sys.exit(_print_help(sys.argv[1:]))
    sys.argv[1:] = flags_first(quote_numeric_choices(sys.argv[1:]))
    os.environ.setdefault("HYDRA_FULL_ERROR", "1")  # let composition errors reach us, to print them in one line
    multirun = any(a in MULTIRUN_FLAGS for a in sys.argv[1:])
    # a multirun: a stop reaches the cells, and this process waits for their checkpoints
    with interrupts.forwarding() if multirun else contextlib.nullcontext():
        try:
            _hydra_main()
        except (HydraException, OmegaConfBaseException) as exc:
            print(f"peglab: error: {one_line(exc)}", file=sys.stderr)
            sys.exit(2)
        except AssertionError:  # OmegaConf asserts on a key under an unset section (algo.pi.kp=... with algo=ppo)
            line = section_error(sys.argv[1:])
            if line is None:
                raise
            print(f"peglab: error: {line}", file=sys.stderr)
            sys.exit(2)
        if (signum := interrupts.requested()) is not None:
            sys.exit(128 + signum)
    if sweep.EXIT_STATUS:
        sys.exit(sweep.EXIT_STATUS)
