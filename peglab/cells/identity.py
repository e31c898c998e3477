"""A cell's identity: the config values that make its results, as a folder name (torch-free, Hydra-free).

A cell is `<algo>-net<actor>c<critic>-seed<seed>` when it runs its groups' defaults (the YAML of its `algo`, `net`,
`env` and `scale` options), and that name plus what differs from those defaults otherwise, so every `-m key=a,b`
sweep gives distinct cells:

    ppo_tc-net32c32-seed0                                  the defaults
    ppo_tc-net32c32-seed0-algo.lr=0.0003,env.num_envs=8    up to four overrides by their full dotted key
    ppo_tc-net32c32-seed0-algo.lr=0.0003,...,cfg3f2a9c1d   what does not fit (more than four, over 100 characters,
                                                           a value not safe in a folder name): a hash of them all

The overrides are in provenance.json either way. A readable part reads back as the overrides it shows (keys and
values never hold `,` or `=` outside a list's brackets, a string value is a bare word that reads as no number or
null), and the hash token `cfg<8 hex>` holds no `=`: two different overrides never make one name. Folders named
the earlier ways (no suffix; at most two overrides readable, else a hash) are still found (`folder_name`).

Keys that never change a cell's results, or that the folder's path already holds, never split a cell (`NOT_IDENTITY`):
threads, compile, the speed-ups' switches, progress, logger and device are how a cell runs, not what it computes (a run
may resume on another device: the float-level difference between devices is recorded per run in provenance.json, not
made a second cell); name, out_dir and scale.name are the path above the cell; seed, algo.name and the widths are in the
name; job puts its folder elsewhere (generalization/); restart, scale.seeds and scale.generalization_episode steer what
runs, not what a cell computes. The CLI computes the defaults by composing the groups alone.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

from peglab import names
from peglab.cells.store import RUNTIME_KEYS, CellFiles, config_diff

# the keys a run may change on resumption (store.RUNTIME_KEYS), and those the folder's path or name already holds
NOT_IDENTITY = (*RUNTIME_KEYS, "name", "job", "seed", "algo.name", "net.actor", "net.critic", "scale.name")
GROUPS = ("env", "algo", "net", "scale")  # the config groups whose chosen option defines a cell's defaults
READABLE_MAX = 4  # overrides shown by name; the rest go into a hash
READABLE_CHARS = 100  # the longest readable part (a folder name stays far below 255 bytes)
_SAFE = re.compile(r"^[A-Za-z0-9_.=,+\-\[\]]+$")
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")  # a dotted key shown as it is
_WORD = re.compile(r"^[A-Za-z_][A-Za-z0-9_.+\-]*$")  # a string value shown as it is
_NOT_WORDS = {"null", "true", "false", "Infinity", "NaN"}  # they would read as another type
LEGACY_READABLE_MAX, LEGACY_READABLE_CHARS = 2, 48  # the suffix before issue 23 (`_legacy_suffix`)


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; lists stay values."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def overrides(config: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """The dotted keys (sorted) whose value in `config` differs from `defaults`, identity keys only."""
    have, base = flatten(config), flatten(defaults)
    keys = sorted(set(have) | set(base))
    return {k: have.get(k) for k in keys if not _runtime(k) and have.get(k) != base.get(k)}


def _runtime(key: str) -> bool:
    """Whether a dotted key is one of NOT_IDENTITY or inside one (`speedups.fused_adam` inside `speedups`)."""
    return any(key == n or key.startswith(n + ".") for n in NOT_IDENTITY)


def override_key(override: str) -> str:
    """The dotted key a command-line override names: `algo.lr=3e-4`, `+a.b=1` and `~a.b` -> `algo.lr`, `a.b`."""
    return override.split("=", 1)[0].lstrip("+~")


def format_value(value: Any) -> str:
    """A value as it reads on the command line: 0.0003, true, [1.0,20.0], null."""
    return json.dumps(value, separators=(",", ":")).replace('"', "")


def _readable(value: Any) -> bool:
    """Whether a value can be shown in a folder name and read back as itself: numbers, booleans, null, bare
    words, and lists of them."""
    if isinstance(value, str):
        return bool(_WORD.match(value)) and value not in _NOT_WORDS
    if isinstance(value, list):
        return all(_readable(v) for v in value)
    return value is None or isinstance(value, (bool, int, float)) and _SAFE.match(format_value(value)) is not None


def _digest(over: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(sorted(over.items()), default=str).encode()).hexdigest()[:8]


def suffix(over: dict[str, Any]) -> str:
    """'' for the defaults; else `-k=v,k2=v2` of the overrides (sorted by key) that fit: at most READABLE_MAX
    of them in READABLE_CHARS, each safe in a folder name; a `cfg<8 hex>` hash of all the overrides ends it when
    any is left out (`-cfg<8 hex>` alone when none fits)."""
    if not over:
        return ""
    shown: list[str] = []
    for key, value in sorted(over.items()):
        part = f"{key}={format_value(value)}"
        if (len(shown) < READABLE_MAX and _KEY.match(key) and _readable(value)
                and len(",".join([*shown, part])) <= READABLE_CHARS):
            shown.append(part)
    if len(shown) < len(over):
        shown.append(f"cfg{_digest(over)}")
    return "-" + ",".join(shown)


def _legacy_suffix(over: dict[str, Any]) -> str:
    """The suffix cells were named with before issue 23: `-k=v,k2=v2` for at most two short safe overrides,
    else `-cfg<8 hex>` (kept so that `folder_name` finds those folders)."""
    if not over:
        return ""
    readable = ",".join(f"{k}={format_value(v)}" for k, v in sorted(over.items()))
    if len(over) <= LEGACY_READABLE_MAX and len(readable) <= LEGACY_READABLE_CHARS and _SAFE.match(readable):
        return f"-{readable}"
    return f"-cfg{_digest(over)}"


def _base_name(config: dict[str, Any]) -> str:
    return names.cell_name(config["algo"]["name"], config["net"]["actor"], config["net"]["critic"], config["seed"])


def cell_name(config: dict[str, Any], over: dict[str, Any]) -> str:
    """The cell folder (relative to its sweep folder) of a resolved config and its identity overrides."""
    return _base_name(config) + suffix(over)


GROUPS_DIR = "groups"  # a replicate group's own folder (its Hydra record and log) under the sweep folder


def group_name(config: dict[str, Any], over: dict[str, Any]) -> str:
    """`groups/<algo>-net<a>c<c>-seeds<s0>_<s1>..[-<overrides>]`: where a group job (`seed` a list) keeps its Hydra
    record and log; each seed's cell is its usual folder beside the group's."""
    seeds = config["seed"]
    tag = "_".join(str(s) for s in seeds) if len(seeds) <= 8 else f"{seeds[0]}-{seeds[-1]}x{len(seeds)}"
    base = names.cell_name(config["algo"]["name"], config["net"]["actor"], config["net"]["critic"], 0)
    return f"{GROUPS_DIR}/{base.rsplit('-seed', 1)[0]}-seeds{tag}{suffix(over)}"


def group_folders(parent: Path, config: dict[str, Any], over: dict[str, Any]) -> list[str]:
    """Each seed's cell folder under `parent` for a config whose `seed` is one seed or a list of them."""
    seeds = config["seed"] if isinstance(config["seed"], list) else [config["seed"]]
    return [folder_name(parent, {**config, "seed": s}, over) for s in seeds]


def label(over: dict[str, Any]) -> str:
    """The overrides as one readable string for tables and figures ('' for the defaults)."""
    return " ".join(f"{k}={format_value(v)}" for k, v in sorted(over.items()))


def folder_name(parent: Path, config: dict[str, Any], over: dict[str, Any]) -> str:
    """The cell's folder under `parent` (its sweep folder, or the generalization/ folder in it).

    Folders written before are named the earlier ways: `<algo>-net<a>c<c>-seed<s>` whatever their overrides
    (before cells had identities), or with the earlier suffix (`_legacy_suffix`: at most two overrides readable,
    else a hash). Where the identity's folder does not exist yet and such an old folder holds this very config,
    the old folder is the cell (it is read, resumed and reported as it is, never retrained under a new name)."""
    name = cell_name(config, over)
    if (parent / name).exists():
        return name
    base = _base_name(config)
    for old_name in dict.fromkeys((base + _legacy_suffix(over), base)):
        if old_name == name:
            continue
        old = CellFiles(parent / old_name)
        if old.config.exists():
            try:
                # scale.wide aside: `config` is the composed one, the folder's what ran (peglab.schema.budget), and the
                # old folders were written before the key; a wide cell's budget still differs, as it should
                if not config_diff(old.read_config(), config, (*RUNTIME_KEYS, "scale.wide")):
                    return old_name
            except ValueError:
                pass  # an unreadable old config is not this cell
    return name
