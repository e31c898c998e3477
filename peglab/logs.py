"""Logging: every line names its cell (`[time][<cell>][LEVEL] message`); in a cell run by the command line,
Hydra's job logging (conf/config.yaml `hydra.job_logging`) sends the lines to the console (stderr) and to the
cell's own `peglab.log`. Outside the command line (tests, notebooks) the `peglab` logger follows Python's
defaults; nothing here configures handlers."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

LOG = logging.getLogger("peglab")


class CellFilter(logging.Filter):
    """Adds `record.cell`: the cell the process is running (set by the CLI when a cell starts)."""

    cell = "peglab"

    def filter(self, record: logging.LogRecord) -> bool:
        if not getattr(record, "cell", None):
            record.cell = CellFilter.cell
        return True


class ConsoleFilter(CellFilter):
    """The console's filter: also drops records meant for the log file only (progress while a bar shows it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        super().filter(record)
        return not getattr(record, "file_only", False)


def set_cell(name: str) -> None:
    CellFilter.cell = name


@contextlib.contextmanager
def cell_log_files(folders: Sequence[Path], logger: logging.Logger, formatter: logging.Formatter | None,
                   filters: Sequence[logging.Filter | logging.Filterer] = ()) -> Iterator[None]:
    """While the block runs, `logger`'s lines also go to each folder's peglab.log (made if missing), with this
    formatter and these filters: a replicate group's seeds each get the file a lone cell gets."""
    handlers = []
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
        h = logging.FileHandler(folder / "peglab.log")
        if formatter is not None:
            h.setFormatter(formatter)
        for f in filters:
            h.addFilter(f)
        logger.addHandler(h)
        handlers.append(h)
    try:
        yield
    finally:
        for h in handlers:
            logger.removeHandler(h)
            h.close()
