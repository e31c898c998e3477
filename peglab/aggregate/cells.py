"""Read the cells under a folder, verify them, and report their status (torch-free).

A cell is trusted only when its `DONE` marker exists and the sha256 of each metrics table matches the checksum
recorded when it finished; a cell whose files do not match is reported as `corrupt`, naming the file, and left
out of every table. Other statuses come from provenance.json: running, failed, interrupted.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml

from peglab import names
from peglab.cells.identity import label
from peglab.cells.store import sha256_file

CORRUPT = "corrupt"
CELL_COLUMNS = ("cell", "status", "algo", "net_actor", "net_critic", "seed", "overrides", "scale", "episodes",
                names.TRAIN_RETURN_LAST, "frac_final_error_gt_0.4", "frac_final_error_gt_0.2", "problem")


@dataclass
class Cell:
    root: Path
    status: str
    config: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    problem: str = ""
    # the overrides that name the cell (peglab.cells.identity); {}: defaults
    identity: dict = field(default_factory=dict)

    @property
    def overrides(self) -> str:
        return label(self.identity)

    def row(self) -> dict:
        c, s = self.config, self.summary
        fr = s.get("final_error_fractions", {}).get("train", {})
        return {"cell": str(self.root), "status": self.status, "algo": c.get("algo", {}).get("name"),
                "net_actor": c.get("net", {}).get("actor"), "net_critic": c.get("net", {}).get("critic"),
                "seed": c.get("seed"), "overrides": self.overrides, "scale": c.get("scale", {}).get("name"),
                "episodes": s.get("episodes"),
                names.TRAIN_RETURN_LAST: s.get(names.TRAIN_RETURN_LAST),
                "frac_final_error_gt_0.4": fr.get(names.FRAC_ERR_GT_04),
                "frac_final_error_gt_0.2": fr.get(names.FRAC_ERR_GT_02), "problem": self.problem}


def read_cell(root: Path) -> Cell:
    """One cell folder, verified. Never raises for a damaged cell: it comes back `corrupt` with the reason."""
    try:
        config = yaml.safe_load((root / names.CONFIG_FILE).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        return Cell(root, CORRUPT, problem=f"{root / names.CONFIG_FILE} cannot be read ({exc})")
    prov_path = root / names.PROVENANCE_FILE
    try:
        prov = json.loads(prov_path.read_text()) if prov_path.exists() else {}
    except (OSError, json.JSONDecodeError) as exc:
        return Cell(root, CORRUPT, config, problem=f"{prov_path} cannot be read ({exc})")
    ident = prov.get("identity") or {}  # absent in folders written before cells had identities: the defaults
    if not (root / names.DONE_FILE).exists():
        status = prov.get("status", "pending")
        error = (prov.get(names.PROVENANCE_ERROR) or "").strip().splitlines()
        return Cell(root, names.RUNNING if status == names.DONE else status, config,
                    problem=error[-1] if error else "", identity=ident)
    corrupt = lambda problem: Cell(root, CORRUPT, config, problem=problem, identity=ident)  # noqa: E731
    recorded = prov.get("checksums")
    if not recorded:
        return corrupt(f"{prov_path} records no checksums for the metrics tables")
    for fname, digest in recorded.items():
        path = root / fname
        if not path.exists():
            return corrupt(f"{path} is missing")
        if sha256_file(path) != digest:
            return corrupt(f"{path} does not match its recorded checksum (changed after the cell finished)")
    try:
        summary = json.loads((root / names.SUMMARY_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return corrupt(f"{root / names.SUMMARY_FILE} cannot be read ({exc})")
    return Cell(root, names.DONE, config, summary, identity=ident)


def find_cells(folder: Path) -> list[Cell]:
    return [read_cell(p.parent) for p in sorted(Path(folder).rglob(names.CONFIG_FILE))
            if p.parent.name != ".hydra"]


def cells_table(cells: list[Cell]) -> pd.DataFrame:
    return pd.DataFrame([c.row() for c in cells], columns=list(CELL_COLUMNS))


def status_counts(cells: list[Cell]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in cells:
        out[c.status] = out.get(c.status, 0) + 1
    return out
