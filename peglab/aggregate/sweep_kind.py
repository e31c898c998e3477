"""Which report a sweep folder gets: the paper's (peglab.aggregate.paper), the arms' (peglab.aggregate.arms), or
both (torch-free, Hydra-free: it reads the sweep records as YAML).

- A *preset sweep* is a folder where a record under `sweeps/` names an experiment preset
  (`sweeps/<preset>-<hash>.yaml`, peglab.schema.presets.PRESETS; peglab.cli.sweep writes them), or the presets' own
  folder `<out_dir>/paper/<scale>` (every preset's `name: paper`; this also covers a folder without records: a
  copy, cells run one at a time). It gets the paper's report over its *preset cells*: the PI and generalization
  cells, and the trained cells of an (algo, net) in some preset's grid that override nothing beyond what the
  folder's trained cells share, or only keys a preset's sweep record sets on its command line (`experiment=stability
  -m algo.lr=1e-4,3e-4`: the paper's claims once per value, as before).
- The trained cells left over (another algo or width, or a key a plain sweep set: `peglab -m name=paper
  algo.lr=...`) are *extra arms*: a preset sweep with any also gets arms.md, over all its trained arms (the
  presets' and the extra ones side by side), and its report.md links it.
- Any other folder (`peglab -m algo.lr=1e-4,3e-4` records `sweeps/sweep-<hash>.yaml`; cells run one at a time
  under outputs/default/) gets arms.md, and a report.md that points to it: none of the paper's claims, which its
  cells were not run for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from peglab import names
from peglab.aggregate.cells import Cell
from peglab.aggregate.data import _is_general, _trained, common_overrides
from peglab.cells.identity import override_key
from peglab.schema.presets import PRESETS, preset_arms

PRESET_FOLDER = "paper"  # every preset's `name`: outputs/paper/<scale>
_ABSENT = object()


@dataclass
class Split:
    """How a sweep folder's cells are reported: the paper's report over `paper` (preset sweeps only), arms.md
    over every trained arm when `arms`."""

    preset: bool
    why: str  # the rule's reading, for the reports
    paper: list[Cell]
    extra: list[Cell]  # trained cells outside `paper`
    refused: str = ""  # why the paper's report could not be made of `paper` (its cells differ in their scale)

    @property
    def arms(self) -> bool:
        return not self.preset or bool(self.extra) or bool(self.refused)


def _records(root: Path) -> dict[str, list[str]]:
    """Each sweep record's experiment (`<experiment>-<hash>.yaml`) -> the keys its command line sets."""
    out: dict[str, list[str]] = {}
    for path in sorted((root / names.SWEEPS_DIR).glob("*.yaml")):
        try:
            overrides = (yaml.safe_load(path.read_text()) or {}).get("overrides") or []
        except (OSError, yaml.YAMLError):
            overrides = []
        keys = [override_key(str(o)) for o in overrides if "=" in str(o)]
        out.setdefault(path.stem.rsplit("-", 1)[0], []).extend(keys)
    return out


def arm_key(cell: Cell) -> tuple:
    """(algo, actor, critic) of a cell."""
    c = cell.config
    return c.get("algo", {}).get("name"), c.get("net", {}).get("actor"), c.get("net", {}).get("critic")


def beyond_shared(cell: Cell, common: dict) -> dict:
    """The cell's identity overrides that `common` (those some set of cells shares) does not hold."""
    return {k: v for k, v in cell.identity.items() if common.get(k, _ABSENT) != v}


def split_sweep(root: Path, cells: list[Cell]) -> Split:
    """The module docstring's rule, for the cells of one sweep folder (in their order: a folder of preset cells
    only gives the paper's report exactly the cells, in the order, it read before)."""
    records = _records(root)
    named = sorted(e for e in records if e in PRESETS)
    trained = [c for c in cells if _trained(c) and not _is_general(c)]
    if named:
        why = "its sweep records name the preset" + ("s " if len(named) > 1 else " ") + ", ".join(named)
    elif Path(root).resolve().parent.name == PRESET_FOLDER:
        why = f"it is the presets' folder `{PRESET_FOLDER}/{Path(root).resolve().name}`"
    else:
        seen = ", ".join(f"`{names.SWEEPS_DIR}/{e}-*.yaml`" for e in records)
        why = (f"its sweep records ({seen}) name no experiment preset" if records else "it has no sweep record")
        return Split(False, f"{why}, and it is not a `{PRESET_FOLDER}/<scale>` folder", [], trained)
    grid = {(a.algo, a.actor, a.critic) for p in PRESETS for a in preset_arms(p)}
    swept = {k for e in named for k in records[e]}
    common = common_overrides([c for c in cells if _trained(c)])
    paper = [c for c in cells if not _trained(c)
             or (arm_key(c) in grid and set(beyond_shared(c, common)) <= swept)]
    kept = {id(c) for c in paper}
    return Split(True, why, paper, [c for c in trained if id(c) not in kept])
