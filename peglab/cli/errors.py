"""Hydra's and OmegaConf's composition errors as one line: what failed, why, and what is allowed."""

from __future__ import annotations

import re

_BAD_CHOICE = re.compile(r"Invalid value '(?P<value>[^']*)', expected one of \[(?P<allowed>[^\]]*)\]\s+"
                         r"full_key: (?P<key>\S+)")
_NOT_A_KEY = re.compile(r"Key '[^']+' not in '\w+'\s+full_key: (?P<key>[\w.]+)")


def closest_key(full_key: str) -> str | None:
    """The schema's key closest to a typo'd one (`algo.lrr` -> `algo.lr`), among its section's keys; None if
    none is close (difflib's ratio >= 0.6) or the section is not a dataclass of the schema."""
    import dataclasses
    import difflib
    import typing

    from peglab.algos import SECTIONS
    from peglab.config import RunConfig

    *parents, last = full_key.split(".")
    node: type = RunConfig
    for part in parents:
        hints = typing.get_type_hints(node) if dataclasses.is_dataclass(node) else {}
        if part not in hints and part not in SECTIONS:
            return None
        hint = hints.get(part, SECTIONS.get(part))
        node = next((a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)), hint)  # Optional[X] -> X
        if not dataclasses.is_dataclass(node):
            return None
    found = difflib.get_close_matches(last, [f.name for f in dataclasses.fields(node)], n=1)
    return ".".join([*parents, found[0]]) if found else None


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
    m = _NOT_A_KEY.search(f"{exc} {exc.__cause__}")
    if m and (near := closest_key(m["key"])):
        parts.append(f"config key '{m['key']}' does not exist: did you mean '{near}'?")
    if "Key 'seeds' not in 'RunConfig'" in f"{exc} {exc.__cause__}":  # the spelling `seed` takes instead
        parts.append("config key 'seeds' does not exist: a replicate group (every seed trained in one process) is "
                     "seed=[0,1,2]; scale.seeds is the list a preset trains")
    for e in (exc, exc.__cause__):
        if e is None:
            continue
        lines = [ln.strip().removeprefix("ValueError raised while resolving interpolation: ")
                 for ln in str(e).strip().splitlines() if ln.strip()]
        parts += [ln.rstrip(".") for ln in lines
                  if not ln.startswith(("To append", "reference_type", "object_type", "full_key: hydra."))]
    return "; ".join(dict.fromkeys(parts))


def section_error(overrides: list[str]) -> str | None:
    """The one line for an override under an algorithm section the chosen algo does not have (`algo.pi.kp=[1]`
    with algo=ppo_tc: OmegaConf asserts on the unset section), naming the algorithms that own it; None if no
    override is of that kind."""
    from peglab.algos import REGISTRY, SECTIONS
    from peglab.cells.identity import override_key

    for arg in overrides:
        key = override_key(arg)
        parts = key.split(".")
        if len(parts) >= 3 and parts[0] == "algo" and parts[1] in SECTIONS:
            owners = [name for name, a in REGISTRY.items() if a.section == parts[1]]
            algo = next((a.split("=", 1)[1] for a in overrides if a.startswith("algo=")), None)
            if algo in owners:
                return None  # the section exists: the assertion came from elsewhere
            chosen = f"algo={algo}" if algo else "the chosen algo"
            return (f"config key '{key}': {chosen} has no algo.{parts[1]} section; it belongs to "
                    f"{', '.join(f'algo={o}' for o in owners)} (choose one of those, or drop the override)")
    return None
