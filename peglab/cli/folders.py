"""Where cells live: the cell folder Hydra makes (its `${peglab_cell:}`, `${peglab_name:}` and `${peglab_out:}`
resolvers), a config's cells' parent folder, and the cleanup of a folder whose config was refused."""

from __future__ import annotations

import shutil
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from peglab import names
from peglab.cells import identity
from peglab.cli.compose import cell_identity, plain, quote_numeric_choices
from peglab.envs import task
from peglab.locations import CONF_DIR
from peglab.schema.validation import check_name


def cells_parent(config: dict) -> Path:
    """The folder a resolved config's cells live in: <out_dir>/<name>/<scale>[/generalization]."""
    parent = Path(str(config["out_dir"])) / str(config["name"]) / str(config["scale"]["name"])
    return parent / names.GENERALIZATION_DIR if config["job"] == names.JOB_GENERALIZE else parent


def group_cell_dirs(config: dict, over: dict) -> list[Path] | None:
    """Each seed's cell folder of a replicate group (`seed` a list; None for one seed): beside the group's folder,
    named by the seed's identity."""
    if not isinstance(config["seed"], list):
        return None
    parent = cells_parent(config)
    return [parent / f for f in identity.group_folders(parent, config, over)]


def _cell_folder(*, _root_: DictConfig) -> str:
    """`${peglab_cell:}` in conf/config.yaml's hydra.run.dir and hydra.sweep.subdir: the cell's folder name, or a
    replicate group's (`seed` a list: `groups/...`, peglab.cells.identity.group_name)."""
    config = plain(_root_)
    over = cell_identity(config, _root_.hydra.runtime.choices)
    if isinstance(config["seed"], list):
        return identity.group_name(config, over)
    return identity.folder_name(cells_parent(config), config, over)


def _checked_name(name: str) -> str:
    """`${peglab_name:${name}}` in the run and sweep folders: refuse a `name` that is not one folder name before
    Hydra creates any folder (`name=../../x` would otherwise write outside out_dir)."""
    check_name(str(name))
    return str(name)


def _checked_out_dir(out_dir: str) -> str:
    """`${peglab_out:${out_dir}}` in the run and sweep folders: refuse an out_dir that cannot be a folder (a file
    on its path, a parent in which no folder can be made) before Hydra creates any folder. Whether a folder can be
    made is tried, not guessed from permission bits (root passes those on /proc, where mkdir fails): an empty
    probe folder is made in the nearest existing one and removed at once."""
    import os
    import tempfile

    from peglab.schema.checks import fail

    path = Path(str(out_dir)).expanduser()
    for folder in (path, *path.parents):
        if folder.exists():
            if not folder.is_dir():
                fail("out_dir", str(out_dir), f"{folder} is a file, not a folder: choose a folder for the cells")
            try:
                os.rmdir(tempfile.mkdtemp(prefix=".peglab-probe-", dir=folder))
            except OSError as exc:
                what = "use it" if folder == path else "create it"
                fail("out_dir", str(out_dir), f"cannot {what}: no folder can be made in {folder} ({exc.strerror})")
            break
    return str(out_dir)


def _pi_gains(key: str, env_name: str) -> list[float]:
    """conf/algo/pi.yaml's gains: the task's PI baseline (`peglab.envs.Task.pi_gains`)."""
    return [float(v) for v in task(env_name).pi_gains[key]]


if not OmegaConf.has_resolver("peglab_cell"):
    OmegaConf.register_new_resolver("peglab_cell", _cell_folder)
    OmegaConf.register_new_resolver("peglab_pi", _pi_gains)
    OmegaConf.register_new_resolver("peglab_name", _checked_name)
    OmegaConf.register_new_resolver("peglab_out", _checked_out_dir)

def cell_dir(overrides: list[str] | tuple[str, ...] = ()) -> Path:
    """The folder a single run with these overrides writes (`hydra.run.dir`): for tests, notebooks, benchmarks."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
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
