"""An append-only CSV table with a fixed header: how a cell's curve, eval and audit rows are kept."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from peglab.cells.atomic import atomic_write, sha256_file


class Table:
    """An append-only CSV table with a fixed header, flushed after every batch of rows.

    `added`: the last this many columns came in a later peglab: a file written before them reads with those
    fields empty, and is rewritten with the whole header (its rows kept, the new fields empty) before rows are
    appended to it, so a cell resumed by a newer peglab stays one table."""

    def __init__(self, path: Path, columns: Sequence[str], added: int = 0):
        self.path, self.columns, self.added = path, tuple(columns), added

    def _older(self, header: Sequence[str]) -> bool:
        """Whether `header` is this table's header before its added columns."""
        return self.added > 0 and len(self.columns) - self.added <= len(header) < len(self.columns) \
            and tuple(header) == self.columns[:len(header)]

    def append(self, rows: Iterable[Sequence[Any]]) -> None:
        if self.path.exists() and self.added:
            with open(self.path, newline="") as f:
                header = next(csv.reader(f), None)
            if header is not None and self._older(header):
                self.keep(lambda r: True)  # the whole header first: the old rows gain empty fields
        new = not self.path.exists()
        with open(self.path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(self.columns)
            w.writerows(rows)
            f.flush()

    def read(self) -> list[dict[str, str]]:
        """The rows, checked against the header. A last line without its newline (a write cut short by a kill)
        is dropped; any other damage is a ValueError naming the file and the line."""
        if not self.path.exists():
            return []
        try:
            text = self.path.read_text()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{self.path} is corrupt (not text: {exc}); delete the cell folder to start over") \
                from exc
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
        reader = csv.reader(io.StringIO(text))
        header = next(reader, None)
        if header is None:
            return []
        older = self._older(header)
        if tuple(header) != self.columns and not older:
            raise ValueError(f"{self.path} has the columns {header}, expected {list(self.columns)} (corrupt, or "
                             "written by an incompatible peglab); delete the cell folder to start over")
        rows = []
        width, missing = len(header), [""] * (len(self.columns) - len(header))
        for lineno, values in enumerate(reader, start=2):
            if len(values) != width:
                raise ValueError(f"{self.path} line {lineno} is corrupt ({len(values)} fields, expected "
                                 f"{width}); delete the cell folder to start over")
            rows.append(dict(zip(self.columns, [*values, *missing], strict=True)))
        return rows

    def keep(self, predicate: Callable[[dict[str, str]], bool]) -> None:
        """Rewrite the table atomically with only the rows `predicate` accepts (used when resuming)."""
        if not self.path.exists():
            return
        rows = []
        for r in self.read():
            try:
                if predicate(r):
                    rows.append(r)
            except ValueError as exc:
                raise ValueError(f"{self.path} holds a corrupt row {r} ({exc}); delete the cell folder to start "
                                 "over") from exc
        self.rewrite(rows)

    def rewrite(self, rows: Sequence[dict[str, Any]]) -> None:
        """Replace the table's rows, atomically, with the whole header (rows: column -> value)."""
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.columns)
        w.writerows([r[c] for c in self.columns] for r in rows)
        atomic_write(self.path, buf.getvalue())

    def checksum(self) -> str | None:
        return sha256_file(self.path) if self.path.exists() else None
