"""The command line: `peglab [overrides]` (or `python -m peglab`), and its subcommands. The only layer that knows
Hydra.

One command, two kinds of arguments: `peglab aggregate|status|audit|knobs|reproduce ...` runs a subcommand (each
with its own `--help`), anything else is Hydra's (overrides `key=value`, `-m`, `--cfg job`, `--help`). One entry
point to learn and to put on a cluster's PATH; no override can be mistaken for a subcommand (overrides hold `=` or start
with `-`, `+` or `~`); `python -m peglab.aggregate` and the other modules keep working as aliases.

Hydra composes `conf/` onto the typed schema (`peglab.config.RunConfig`), the result is validated, and the cell
runs in the folder Hydra chose (`hydra.run.dir`, or the sweep's subdir with `-m`).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import re
import shutil
import sys
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from peglab import conf_dir, identity, names
from peglab.config import RunConfig
from peglab.logs import LOG, set_cell
from peglab.mirror import check_logger
from peglab.validation import check_name, validate

CONF_DIR = str(conf_dir())

ConfigStore.instance().store(name="peglab_schema", node=RunConfig)


@functools.lru_cache(maxsize=64)
def group_defaults(choices: tuple[tuple[str, str], ...]) -> dict:
    """The resolved config of these group options alone (no preset, no other override): a cell's defaults."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    overrides = quote_numeric_choices([f"{g}={c}" for g, c in choices])
    gh = GlobalHydra.instance()
    if gh.is_initialized():
        cfg = gh.hydra.compose_config("config", overrides, run_mode=RunMode.RUN, with_log_configuration=False)
    else:
        from hydra import compose as hydra_compose
        from hydra import initialize_config_dir

        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = hydra_compose(config_name="config", overrides=overrides)
    return _plain(cfg)


def _plain(cfg: DictConfig) -> dict:
    """The resolved config without Hydra's own node."""
    return OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)


def cell_identity(config: dict, choices: dict) -> dict:
    """The identity overrides (peglab.identity) of a resolved config composed with these group choices."""
    key = tuple((g, str(choices[g])) for g in identity.GROUPS if choices.get(g) is not None)
    return identity.overrides(config, group_defaults(key))


def cells_parent(config: dict) -> Path:
    """The folder a resolved config's cells live in: <out_dir>/<name>/<scale>[/generalization]."""
    parent = Path(str(config["out_dir"])) / str(config["name"]) / str(config["scale"]["name"])
    return parent / names.GENERALIZATION_DIR if config["job"] == "generalize" else parent


def _cell_folder(*, _root_: DictConfig) -> str:
    """`${peglab_cell:}` in conf/config.yaml's hydra.run.dir and hydra.sweep.subdir: the cell's folder name, or a
    replicate group's (`seed` a list: `groups/...`, peglab.identity.group_name)."""
    config = _plain(_root_)
    over = cell_identity(config, _root_.hydra.runtime.choices)
    if isinstance(config["seed"], list):
        return identity.group_name(config, over)
    return identity.folder_name(cells_parent(config), config, over)


def _checked_name(name: str) -> str:
    """`${peglab_name:${name}}` in the run and sweep folders: refuse a `name` that is not one folder name before
    Hydra creates any folder (`name=../../x` would otherwise write outside out_dir)."""
    check_name(str(name))
    return str(name)


if not OmegaConf.has_resolver("peglab_cell"):
    OmegaConf.register_new_resolver("peglab_cell", _cell_folder)
    OmegaConf.register_new_resolver("peglab_name", _checked_name)

# Hydra's override parser reads `net=64` as the integer 64, which it refuses as a config group option. Group
# options named by numbers are quoted before Hydra sees them, so `net=64` and `-m net=32,256,512c32` work as typed.
NUMERIC_GROUPS = ("net",)
_GROUP_KEYS = "|".join(NUMERIC_GROUPS)
_NUMERIC_CHOICE = re.compile(rf"^(?P<key>[+~]?(?:{_GROUP_KEYS}))=(?P<values>\w+(?:,\w+)*)$")


def quote_numeric_choices(args: list[str]) -> list[str]:
    """`net=32,256,512c32` -> `net='32','256',512c32`; every other argument unchanged."""
    out = []
    for arg in args:
        m = _NUMERIC_CHOICE.match(arg)
        if m:
            arg = f"{m['key']}=" + ",".join(f"'{v}'" if v.isdigit() else v for v in m["values"].split(","))
        out.append(arg)
    return out


def flags_first(args: list[str]) -> list[str]:
    """`experiment=x -m net=32` -> `-m experiment=x net=32`: Hydra's argparse refuses flags between overrides."""
    flags = [a for a in args if a in ("-m", "--multirun")]
    return flags + [a for a in args if a not in flags]


def to_run_config(cfg: DictConfig) -> RunConfig:
    """The typed, validated config of a composed Hydra config (raises ValueError on a cross-field rule)."""
    run_cfg = OmegaConf.to_object(cfg)
    assert isinstance(run_cfg, RunConfig)
    validate(run_cfg)
    check_logger(run_cfg.logger)
    return run_cfg


def compose(overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """Compose and validate a config as the command line would (for tests and notebooks)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        try:
            cfg = hydra_compose(config_name="config", overrides=quote_numeric_choices(list(overrides)))
        except (HydraException, OmegaConfBaseException) as exc:  # a typo'd choice, key or type: as the CLI says it
            raise ValueError(one_line(exc)) from exc
        return to_run_config(cfg)


def cell_dir(overrides: list[str] | tuple[str, ...] = ()) -> Path:
    """The folder a single run with these overrides writes (`hydra.run.dir`): for tests, notebooks, benchmarks."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=quote_numeric_choices(list(overrides)),
                            return_hydra_config=True)
        return Path(str(cfg.hydra.run.dir))


def _remove_hydra_leftovers(cell_dir: Path, out_dir: Path) -> None:
    """Hydra makes the cell folder before the config is checked; a refused config leaves no folder behind."""
    if (cell_dir / names.CONFIG_FILE).exists():
        return  # a real cell lives here
    shutil.rmtree(cell_dir / ".hydra", ignore_errors=True)
    (cell_dir / "peglab.log").unlink(missing_ok=True)
    out_dir = out_dir.resolve()
    for folder in (cell_dir.resolve(), *cell_dir.resolve().parents):
        if folder == out_dir or out_dir not in folder.parents:
            break  # never above or at out_dir
        try:
            folder.rmdir()  # only empty folders, up to the first one that is not empty
        except OSError:
            break


SWEEP_EXIT: int | None = None  # set by peglab.cli.sweep.SweepStatus when a multirun ends: 0 iff every cell is done


def _in_multirun() -> bool:
    from hydra.types import RunMode

    return HydraConfig.get().mode == RunMode.MULTIRUN


def parallel_cells() -> int:
    """How many cells run at once on this machine, read from the Hydra launcher; `threads=auto` gives each cell its
    share of the cores. One for a single run and for the basic launcher (cells one after the other); joblib's
    `n_jobs` (-1: all cores, -2: all but one, as joblib counts); one for SLURM, whose job sees only its own
    allocation (peglab.threads.usable_cores); as many as cores (one thread each) for submitit_local and others."""
    from peglab.threads import usable_cores

    if not _in_multirun():
        return 1
    launcher = HydraConfig.get().launcher
    target = str(launcher.get("_target_", ""))
    cores = usable_cores()
    if target.endswith(".BasicLauncher"):
        return 1
    if target.endswith(".JoblibLauncher"):
        n_jobs = launcher.get("n_jobs")
        n = 1 if n_jobs is None else int(n_jobs)
        return max(1, cores + 1 + n if n < 0 else n)
    if target.endswith(".SlurmLauncher"):
        return 1
    return cores


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    """One cell. In a sweep a failing cell is reported and the sweep goes on (the status table says what failed)."""
    from peglab.store import CellBusy

    cell_dir = Path(HydraConfig.get().runtime.output_dir)
    set_cell(cell_dir.name if cell_dir.parent.name != names.GENERALIZATION_DIR
             else f"{names.GENERALIZATION_DIR}/{cell_dir.name}")
    try:
        run_cfg = to_run_config(cfg)
        from peglab.interrupts import CellInterrupted
        from peglab.jobs import run_job  # here, so that --help and config errors stay fast

        try:
            config = OmegaConf.to_container(cfg, resolve=True)
            over = cell_identity(config, HydraConfig.get().runtime.choices)
            cell_dirs = None
            if isinstance(run_cfg.seed, list):  # a replicate group: each seed's cell beside the group's folder
                parent = cells_parent(config)
                cell_dirs = [parent / f for f in identity.group_folders(parent, config, over)]
            with _cell_logs(cell_dirs or []):
                LOG.info(run_job(run_cfg, cell_dir, parallel_cells=parallel_cells(), identity=over,
                                 cell_dirs=cell_dirs))
        except CellInterrupted as exc:
            LOG.warning(f"peglab: {exc}")
            sys.exit(128 + exc.signum)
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


@contextlib.contextmanager
def _cell_logs(cell_dirs: list[Path]):
    """A replicate group's log lines also go to each seed's own `peglab.log` (Hydra's file handler writes the
    group folder's), so that every cell folder holds the same files as a lone cell's."""
    source = next((h for h in logging.getLogger().handlers if isinstance(h, logging.FileHandler)), None)
    handlers = []
    for d in cell_dirs:
        d.mkdir(parents=True, exist_ok=True)
        h = logging.FileHandler(d / "peglab.log")
        if source is not None:
            h.setFormatter(source.formatter)
            for f in source.filters:
                h.addFilter(f)
        logging.getLogger().addHandler(h)
        handlers.append(h)
    try:
        yield
    finally:
        for h in handlers:
            logging.getLogger().removeHandler(h)
            h.close()


_BAD_CHOICE = re.compile(r"Invalid value '(?P<value>[^']*)', expected one of \[(?P<allowed>[^\]]*)\]\s+"
                         r"full_key: (?P<key>\S+)")


def one_line(exc: BaseException) -> str:
    """A Hydra/OmegaConf composition error as one line: what failed, why, and what is allowed."""
    from hydra.errors import MissingConfigException

    if isinstance(exc, MissingConfigException):  # an unknown group option: name the group and its options
        first = str(exc).strip().splitlines()[0].removeprefix("In 'config': ")
        opts = getattr(exc, "options", None) or []
        options = ", ".join(sorted(opts, key=lambda o: (not o.isdigit(), int(o) if o.isdigit() else 0, o)))
        line = f"{first}; available options: {options}" if options else first
        if "hydra/launcher" in str(exc):
            line += ("; the joblib and submitit launchers are optional: pip install -e '.[launchers]' (or "
                     "hydra-joblib-launcher / hydra-submitit-launcher)")
        return line
    for e in (exc, exc.__cause__):  # a choice key's typo (an Enum in the schema): say it as validate() does
        m = _BAD_CHOICE.search(str(e)) if e is not None else None
        if m:
            allowed = ", ".join(v.strip() for v in m["allowed"].split(","))
            return f"config key '{m['key']}' = '{m['value']}' is invalid: allowed values are {allowed}"
    parts = []
    if "Key 'seeds' not in 'RunConfig'" in f"{exc} {exc.__cause__}":  # the spelling `seed` takes instead
        parts.append("config key 'seeds' does not exist: a replicate group (every seed trained in one process) is "
                     "seed=[0,1,2]; scale.seeds is the list a preset trains")
    for e in (exc, exc.__cause__):
        if e is None:
            continue
        lines = [ln.strip().removeprefix("ValueError raised while resolving interpolation: ")
                 for ln in str(e).strip().splitlines() if ln.strip()]
        parts += [ln.rstrip(".") for ln in lines if not ln.startswith(("To append", "reference_type", "object_type"))]
    return "; ".join(dict.fromkeys(parts))


SUBCOMMANDS = {  # name: (module, function taking argv and returning the exit status, one line of help)
    "aggregate": ("peglab.aggregate.__main__", "main", "reduce a folder of cells to tables, figures and a report"),
    "status": ("peglab.cli.sweep", "status_main", "where each cell of a sweep folder stands (launches nothing)"),
    "audit": ("peglab.cli.audit", "main", "the stability audit of a cell or a checkpoint"),
    "knobs": ("peglab.cli.knobs", "main", "each trained policy's gains and biases at every checkpoint mark"),
    "reproduce": ("peglab.reproduce", "main", "every preset of the paper, then the report (make reproduce-paper)"),
}


def entry(argv: list[str] | None = None) -> None:
    """The `peglab` command: a subcommand by name, else one cell or a sweep through Hydra."""
    import importlib

    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in SUBCOMMANDS:
        module, func, _ = SUBCOMMANDS[argv[0]]
        sys.exit(getattr(importlib.import_module(module), func)(argv[1:]))
    if argv and argv[0] in ("help", "--commands"):
        print("peglab [overrides]           one cell (-m: a sweep); peglab --help for the config groups")
        for name, (_, _, text) in SUBCOMMANDS.items():
            print(f"peglab {name:<21} {text}")
        return
    sys.argv[1:] = argv
    main()


def main() -> None:
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    sys.argv[1:] = flags_first(quote_numeric_choices(sys.argv[1:]))
    os.environ.setdefault("HYDRA_FULL_ERROR", "1")  # let composition errors reach us, to print them in one line
    try:
        _hydra_main()
    except (HydraException, OmegaConfBaseException) as exc:
        print(f"peglab: error: {one_line(exc)}", file=sys.stderr)
        sys.exit(2)
    if SWEEP_EXIT:
        sys.exit(SWEEP_EXIT)
