"""Sweeps that lose nothing: what a sweep launched, where each cell stands, and the sweep's exit status.

A sweep (`python -m peglab ... -m`) records its definition in `<sweep dir>/sweeps/<experiment>-<hash>.yaml`
(the command line's overrides and the preset's `hydra.sweeper.params`) when it starts. From that record the
cells it asked for are expanded again, exactly as Hydra's basic sweeper expands them, composed one by one, and
looked up in their folders without launching anything:

    done      DONE marker written and the folder's config is the cell's config
    failed    the cell raised; provenance.json holds the traceback (the sweep went on)
    running   another live process holds the cell's lock
    interrupted  stopped by a signal or killed (its lock is free): rerunning resumes it from its checkpoint
    pending   no run of this cell yet
    changed   the folder holds a run with another config: rerun with restart=true to start it afresh
    invalid   the cell's config is refused (the message says why)

`peglab status DIR` (or `python -m peglab.status DIR`) prints this table, with each cell's identity overrides
(peglab.cells.identity), for every sweep recorded at or below DIR (`outputs/` finds them all), then one for the cell
folders no sweep record names (a plain run's, the Python API's); a multirun prints its own when it ends and exits
1 unless every cell is done. Part of the CLI layer: it composes configs with Hydra.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import InterpolationResolutionError

from peglab import names
from peglab.locations import CONF_DIR

if TYPE_CHECKING:
    from peglab.cells.store import CellFiles

PENDING, CHANGED, INVALID = names.PENDING, "changed", "invalid"
STATUS_ORDER = (names.DONE, names.FAILED, names.RUNNING, names.INTERRUPTED, PENDING, CHANGED, INVALID)


@dataclass
class CellState:
    subdir: str  # the cell's folder, relative to the sweep dir
    status: str
    detail: str = ""
    overrides: str = ""  # the cell's identity overrides (peglab.cells.identity.label), '' for its groups' defaults


def expand(overrides: list[str], params: dict[str, str]) -> list[list[str]]:
    """The jobs' override lists, in launch order: the basic sweeper's own expansion (command line wins)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    parsed = OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()] + list(overrides))
    (batch,) = BasicSweeper.split_arguments(parsed, None)
    return batch


def write_record(config: DictConfig) -> Path:
    """Save the sweep's definition under <sweep dir>/sweeps/. The same definition keeps its file, relaunched with
    other runtime keys too (`threads`, `device`, ...: how the cells run, not which; the file holds the latest
    launch's overrides), so that resuming a sweep with another thread share adds no record."""
    from peglab.cells.identity import override_key
    from peglab.cells.store import RUNTIME_KEYS, atomic_write, now

    overrides = [str(o) for o in config.hydra.overrides.task]
    raw = config.hydra.sweeper.get("params")  # None for a plain sweep: no preset, only the command line's lists
    params = {} if raw is None else {str(k): str(v) for k, v in OmegaConf.to_container(raw, resolve=True).items()}
    experiment = config.hydra.runtime.choices.get("experiment") or "sweep"
    sweeper = str(config.hydra.sweeper.get("_target_", BASIC))
    defining = [o for o in overrides if override_key(o) not in RUNTIME_KEYS]
    digest = hashlib.sha256(json.dumps([defining, params, sweeper]).encode()).hexdigest()[:8]
    path = Path(config.hydra.sweep.dir) / names.SWEEPS_DIR / f"{experiment}-{digest}.yaml"
    atomic_write(path, yaml.safe_dump({"overrides": overrides, "params": params, "sweeper": sweeper,
                                       "launched": now()}, sort_keys=False))
    return path


BASIC = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
RECORD_ENV = "PEGLAB_SWEEP_RECORD"  # the record's path, for the jobs of a sweep whose sweeper chooses them


def chooses_its_jobs(sweeper: str | None) -> bool:
    """A sweeper other than the basic one (Optuna's) picks each job as it goes: its record cannot be expanded, so
    each job, as it ends, writes its overrides beside the record (`jobs_dir`)."""
    return bool(sweeper) and not str(sweeper).endswith("BasicSweeper")


def jobs_dir(record: Path) -> Path:
    return record.with_suffix(".jobs")


def record_job(record: Path, overrides: list[str]) -> None:
    """One launched job of a sweep that chooses its jobs, a file of its own (parallel jobs never share one)."""
    from peglab.cells.store import atomic_write

    text = json.dumps(list(overrides))
    atomic_write(jobs_dir(record) / f"{hashlib.sha256(text.encode()).hexdigest()[:12]}.yaml",
                 yaml.safe_dump({"overrides": list(overrides)}, sort_keys=False))


def _compose(overrides: list[str]) -> DictConfig:
    gh = GlobalHydra.instance()
    if not gh.is_initialized():
        from hydra import initialize_config_dir

        initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3")
    return gh.hydra.compose_config("config", overrides, run_mode=RunMode.MULTIRUN, with_log_configuration=False)


def cell_states(sweep_dir: Path, job_overrides: list[str]) -> list[CellState]:
    """Compose one job of a sweep and read its cells' folders (one, or each seed's of a replicate group): never
    launches, never writes."""
    from peglab.cells import identity
    from peglab.cells.store import CellFiles, config_diff
    from peglab.cli.compose import cell_identity, to_run_config
    from peglab.cli.folders import group_cell_dirs
    from peglab.config import group_seeds, solo, to_dict

    try:
        cfg = _compose(job_overrides)
        subdir = str(cfg.hydra.sweep.subdir)
        choices = cfg.hydra.runtime.choices
        with open_dict(cfg):
            del cfg["hydra"]  # what the task function sees
        run_cfg = to_run_config(cfg, choices)
        config = OmegaConf.to_container(cfg, resolve=True)
        over = cell_identity(config, choices)
        dirs = group_cell_dirs(config, over)
        if dirs:  # a replicate group: each seed's cell, beside the group's folder
            base = Path(str(config["out_dir"])) / str(config["name"]) / str(config["scale"]["name"])
            cells = [(str(d.relative_to(base)), solo(run_cfg, s))
                     for d, s in zip(dirs, group_seeds(run_cfg), strict=True)]
        else:
            cells = [(subdir, run_cfg)]
    except Exception as exc:  # a refused config is a state of the sweep, not a crash of this command
        return [CellState(" ".join(job_overrides), INVALID, str(exc).splitlines()[0])]
    states = []
    for sub, c in cells:
        root = sweep_dir / sub
        files = CellFiles(root)
        if not files.config.exists():
            states.append(CellState(sub, PENDING, overrides=identity.label(over)))
            continue
        try:
            old = files.read_config()
        except (OSError, ValueError) as exc:
            states.append(CellState(sub, CHANGED, f"{files.config} cannot be read ({exc})", identity.label(over)))
            continue
        diff = config_diff(old, to_dict(c))
        if diff:
            states.append(CellState(sub, CHANGED, f"differs in {', '.join(diff)}: rerun with restart=true",
                                    identity.label(over)))
        else:
            state = folder_state(root, sub)
            state.overrides = identity.label(_recorded_identity(files, over))
            states.append(state)
    return states


def _recorded_identity(files: CellFiles, over: dict[str, Any]) -> dict[str, Any]:
    """The identity a cell's provenance.json recorded when it ran, else the one its composed config gives (a
    folder written before cells had identities records none)."""
    try:
        recorded = files.read_provenance().get("identity")
    except (OSError, ValueError):
        recorded = None
    return recorded if isinstance(recorded, dict) else over


def folder_state(root: Path, subdir: str) -> CellState:
    """The status of a cell folder from its DONE marker, its lock and provenance.json (CellFiles.status)."""
    from peglab.cells.store import CellFiles

    status, detail = CellFiles(root).status()
    return CellState(subdir, status, detail)


def record_states(sweep_dir: Path, record: Path) -> list[CellState]:
    """The cells of one recorded sweep, in launch order (a sweeper that chooses its jobs: those it launched)."""
    data = yaml.safe_load(record.read_text()) or {}
    if chooses_its_jobs(data.get("sweeper")):
        files = sorted(jobs_dir(record).glob("*.yaml"), key=lambda p: (p.stat().st_mtime_ns, p.name))
        jobs = [(yaml.safe_load(f.read_text()) or {}).get("overrides", []) for f in files]
    else:
        jobs = expand(data.get("overrides", []), data.get("params", {}))
    return [state for job in jobs for state in cell_states(sweep_dir, job)]


def find_sweeps(root: Path) -> list[Path]:
    """Every sweep folder at or below `root` (a folder holding a `sweeps/` record folder), sorted. Cell folders
    (they hold a config.yaml and no record), `sweeps/` itself and hidden folders are not searched."""
    import os

    from peglab.cells.store import CellFiles

    found = []
    for folder, subdirs, _ in os.walk(root):
        here = Path(folder)
        if (here / names.SWEEPS_DIR).is_dir():
            found.append(here)
        elif CellFiles(here).config.exists():
            subdirs[:] = []  # a cell: its checkpoints hold no sweep
            continue
        subdirs[:] = sorted(d for d in subdirs if d != names.SWEEPS_DIR and not d.startswith("."))
    return sorted(found)


def find_cell_folders(root: Path) -> list[Path]:
    """Every cell folder at or below `root` (one holding a config.yaml), sorted; none is searched inside (its
    checkpoints and `evaluations/` hold no cell), nor `sweeps/` and hidden folders."""
    import os

    from peglab.cells.store import CellFiles

    found = []
    for folder, subdirs, _ in os.walk(root):
        if CellFiles(folder).config.exists():
            found.append(Path(folder))
            subdirs[:] = []
            continue
        subdirs[:] = sorted(d for d in subdirs if d != names.SWEEPS_DIR and not d.startswith("."))
    return sorted(found)


def sweep_states(sweep_dir: Path) -> list[CellState]:
    """Every cell of every sweep recorded under `sweep_dir`, once each, in launch order."""
    seen: dict[str, CellState] = {}
    for rec in sorted((sweep_dir / names.SWEEPS_DIR).glob("*.yaml")):
        for state in record_states(sweep_dir, rec):
            seen.setdefault(state.subdir, state)
    return list(seen.values())


def format_counts(states: list[CellState]) -> str:
    counts = Counter(s.status for s in states)
    return f"{len(states)} cells: " + ", ".join(f"{counts[k]} {k}" for k in STATUS_ORDER if counts[k])


def format_states(states: list[CellState]) -> str:
    """The table: one line per cell (its folder, status, identity overrides and detail), then the counts."""
    width = max((len(s.subdir) for s in states), default=4)
    over = max((len(s.overrides) for s in states), default=0)
    over = max(over, len("overrides")) if over else 0
    column = (lambda text: f"  {text:<{over}}") if over else (lambda text: "")  # noqa: E731
    lines = [f"{'cell':<{width}}  status     {column('overrides')}  detail"]
    lines += [f"{s.subdir:<{width}}  {s.status:<11}{column(s.overrides)}  {s.detail}".rstrip() for s in states]
    lines.append(format_counts(states))
    return "\n".join(lines)


def exit_status(states: list[CellState]) -> int:
    return 0 if states and all(s.status == names.DONE for s in states) else 1


EXIT_STATUS: int | None = None  # set when a multirun ends (SweepStatus): 0 iff every cell is done; the CLI's exit


class SweepStatus(Callback):
    """Hydra callback (conf/config.yaml): records the sweep, then prints its status table and sets the exit code.

    Hydra turns an exception in a callback into a warning; so the exit code starts at 1 and only a status table
    with every cell done sets it to 0 (a sweep whose record or table failed never exits 0)."""

    record: Path | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        global EXIT_STATUS
        EXIT_STATUS = 1
        try:
            self.record = write_record(config)
        except InterpolationResolutionError:  # e.g. a bad `name`: the launcher refuses it next, in one line
            return
        os.environ[RECORD_ENV] = str(self.record)  # the jobs' processes (joblib, submitit) inherit it

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        record = os.environ.get(RECORD_ENV)
        if record and chooses_its_jobs(config.hydra.sweeper.get("_target_")):
            record_job(Path(record), list(job_return.overrides or []))

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        global EXIT_STATUS
        if self.record is None:
            print("peglab: error: this sweep was not recorded (see the warning above); its cells' states are "
                  "unknown", file=sys.stderr)
            EXIT_STATUS = 1
            return
        sweep_dir = Path(config.hydra.sweep.dir)
        states = record_states(sweep_dir, self.record)
        print(f"peglab: sweep {sweep_dir} ({self.record.name}):\n{format_states(states)}", file=sys.stderr)
        EXIT_STATUS = exit_status(states)


def status_main(argv: list[str] | None = None) -> int:
    """`peglab status DIR`: where each cell at or below DIR stands, those of every sweep recorded there (pending
    ones too) and any other cell folder (a plain run, the Python API's, an interrupted one); launches nothing.
    Exit 0 iff every cell found is done, 1 otherwise, 2 when DIR holds no cell and no sweep record."""
    import argparse

    from peglab.cells import identity
    from peglab.cells.store import CellFiles

    ap = argparse.ArgumentParser(prog="peglab status", description=status_main.__doc__)
    ap.add_argument("folder", type=Path, help="a sweep folder (outputs/<name>/<scale>), a cell folder, or any "
                                              "folder above them (outputs/: everything in it)")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        print(f"peglab status: error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    sweeps = find_sweeps(args.folder)
    every: list[CellState] = []
    seen: set[Path] = set()
    for i, sweep_dir in enumerate(sweeps):
        states = sweep_states(sweep_dir)
        records = ", ".join(p.name for p in sorted((sweep_dir / names.SWEEPS_DIR).glob("*.yaml"))) or "no records"
        print(("\n" if i else "") + f"{sweep_dir} ({records}):\n{format_states(states)}")
        every += states
        seen |= {(sweep_dir / s.subdir).resolve() for s in states}
    loose = []
    for cell in find_cell_folders(args.folder):
        if cell.resolve() not in seen:
            state = folder_state(cell, str(cell.relative_to(args.folder)) if cell != args.folder else cell.name)
            state.overrides = identity.label(_recorded_identity(CellFiles(cell), {}))
            loose.append(state)
    if loose:
        print(("\n" if sweeps else "") + f"{args.folder} (cells outside any sweep record):\n{format_states(loose)}")
        every += loose
    if not every:
        print(f"peglab status: error: no cell folder and no sweep record ({names.SWEEPS_DIR}/) at or below "
              f"{args.folder}", file=sys.stderr)
        return 2
    if len(sweeps) + bool(loose) > 1:
        print(f"\n{len(sweeps)} sweeps{' and the cells outside them' if loose else ''}, {format_counts(every)}")
    return exit_status(every)
