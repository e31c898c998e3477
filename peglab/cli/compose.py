"""Composition: the typed schema in Hydra's ConfigStore, group options named by numbers quoted before Hydra sees
them, and a config composed and validated as the command line would (`compose`, for tests and notebooks)."""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf, open_dict

from peglab.cells import identity
from peglab.cells.loggers import check_logger
from peglab.cli.errors import one_line, section_error
from peglab.config import RunConfig
from peglab.envs import TASKS
from peglab.locations import CONF_DIR
from peglab.schema import budget
from peglab.schema.validation import validate, validate_wide

ConfigStore.instance().store(name="peglab_schema", node=RunConfig)
for _task in TASKS.values():  # each task's `env` section: conf/env/<name>.yaml names it in its defaults
    ConfigStore.instance().store(group="schema/env", name=_task.name, node=_task.config)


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

        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = hydra_compose(config_name="config", overrides=overrides)
    return plain(cfg)


def plain(cfg: DictConfig) -> dict:
    """The resolved config without Hydra's own node."""
    return OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)


def cell_identity(config: dict, choices: dict) -> dict:
    """The identity overrides (peglab.cells.identity) of a resolved config composed with these group choices."""
    key = tuple((g, str(choices[g])) for g in identity.GROUPS if choices.get(g) is not None)
    return identity.overrides(config, group_defaults(key))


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


MULTIRUN_FLAGS = ("-m", "--multirun")


def flags_first(args: list[str]) -> list[str]:
    """`experiment=x -m net=32` -> `-m experiment=x net=32`: Hydra's argparse refuses flags between overrides."""
    flags = [a for a in args if a in MULTIRUN_FLAGS]
    return flags + [a for a in args if a not in flags]


def to_run_config(cfg: DictConfig, choices: Any = None) -> RunConfig:
    """The typed, validated config of a composed Hydra config (without its `hydra` node; `choices`, Hydra's
    runtime.choices, its group options), as its cell runs it: a scale's budget for the widest cells applied
    (peglab.schema.budget), unless the command line set one of its keys. Raises ValueError on a cross-field rule."""
    run_cfg = OmegaConf.to_object(cfg)
    assert isinstance(run_cfg, RunConfig)
    validate_wide(run_cfg.scale.wide)  # under its own keys, whether or not it applies: a narrow cell drops it
    given: list[str] = []
    if budget.is_wide(run_cfg):
        key = tuple((g, str(choices[g])) for g in identity.GROUPS if choices and choices.get(g) is not None)
        given = budget.set_keys(plain(cfg), group_defaults(key))
    run_cfg = validate(budget.apply(run_cfg, given))
    check_logger(run_cfg.logger)
    return run_cfg


@dataclasses.dataclass(frozen=True)
class Composed:
    """One job's config as the command line composes it: `config` the validated RunConfig, `resolved` the plain
    resolved dict (what config.yaml holds), `choices` Hydra's group choices, `run_dir` the job's folder."""

    config: RunConfig
    resolved: dict
    choices: dict
    run_dir: Path


def compose_job(overrides: list[str] | tuple[str, ...] = ()) -> Composed:
    """Compose and validate a job's config as the command line would (ValueError in the CLI's words: a typo'd
    choice, key or type in one line, a key under a section its algo does not have named as such)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    overrides = list(overrides)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        try:
            cfg = hydra_compose(config_name="config", overrides=quote_numeric_choices(overrides),
                                return_hydra_config=True)
            run_dir = Path(str(cfg.hydra.run.dir))
        except (HydraException, OmegaConfBaseException) as exc:  # a typo'd choice, key or type: as the CLI says it
            raise ValueError(one_line(exc)) from exc
        except AssertionError as exc:  # OmegaConf asserts on a key under an unset section (algo.pi.kp=...)
            raise ValueError(section_error(overrides) or str(exc)) from exc
        choices = dict(cfg.hydra.runtime.choices)
        with open_dict(cfg):
            del cfg["hydra"]
        config = to_run_config(cfg, choices)
        return Composed(config, OmegaConf.to_container(cfg, resolve=True), choices, run_dir)


def compose(overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """Compose and validate a config as the command line would (for tests and notebooks)."""
    return compose_job(overrides).config
