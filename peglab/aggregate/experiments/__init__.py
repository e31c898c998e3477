"""The paper's experiments as a registry: one module per preset (`conf/experiment/<name>.yaml`), each with

- `NAME`: the preset's name; `PAPER_SECTION`: the paper's section (the report walks the experiments in its order);
- `figures(pool, out) -> list[Path]`: its figures (PNG, PDF) and the CSV behind each, under `out`;
- `claims(pool, claims)`: its claims, added to a `claims.Claims` collector with the paper's numbers beside ours;
- optionally `report(pool) -> list[str]`: its own sections of report.md (markdown blocks).

Every module of this folder is one: adding a preset is its YAML and its module (docs/architecture.md); the
presets `make reproduce-paper` runs (`peglab.schema.presets.PRESETS`, read from the YAML) and these name the same
experiments (tests/test_aggregate.py checks it).
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType


def _section_key(module: ModuleType) -> tuple[int | str, ...]:
    return tuple(int(p) if p.isdigit() else p for p in module.PAPER_SECTION.split("-"))


_MODULES = [importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)]
EXPERIMENTS: dict[str, ModuleType] = {m.NAME: m for m in sorted(_MODULES, key=_section_key)}
