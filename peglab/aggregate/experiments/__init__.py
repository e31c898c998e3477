"""The paper's experiments as a registry: one module per preset (`conf/experiment/<name>.yaml`), each with

- `NAME`: the preset's name;
- `figures(pool, out) -> list[Path]`: its figures (PNG, PDF) and the CSV behind each, under `out`;
- `claims(pool, claims)`: its claims, added to a `claims.Claims` collector with the paper's numbers beside ours;
- optionally `report(pool) -> list[str]`: its own sections of report.md (markdown blocks).

The report (peglab.aggregate.paper) walks EXPERIMENTS in this order; every preset of `config.PRESETS` has its
module (tests/test_aggregate.py checks it).
"""

from __future__ import annotations

from types import ModuleType

from peglab.aggregate.experiments import generalization, overfitting, stability, terminal_constraint

EXPERIMENTS: dict[str, ModuleType] = {m.NAME: m for m in (terminal_constraint, stability, generalization,
                                                           overfitting)}
