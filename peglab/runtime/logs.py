"""Logging: every line names its cell (`[time][<cell>][LEVEL] message`; a long name by a short tag, `short_tag`);
in a cell run by the command line, Hydra's job logging (conf/config.yaml `hydra.job_logging`) sends the lines to
the console (stderr) and to the cell's own `peglab.log`. Outside the command line (tests, notebooks) the `peglab`
logger follows Python's defaults; nothing here configures handlers."""

from __future__ import annotations

import contextlib
import hashlib
import logging
import re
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


TAG_MAX = 32  # a cell name longer than this is shown on each line by a short tag


def short_tag(name: str) -> str:
    """The cell's tag on its log lines: its name, or where that is longer than TAG_MAX (a sweep's cell, named by
    every override it carries) the name up to its seed(s) and a 6-character hash of the whole name: one cell, one
    tag, and the cells of one sweep apart."""
    if len(name) <= TAG_MAX:
        return name
    m = re.match(r"(.*?-seeds?[\d_]+)", name)
    head = m.group(1) if m and len(m.group(1)) <= TAG_MAX else name[:TAG_MAX - 8]
    return f"{head}+{hashlib.sha1(name.encode()).hexdigest()[:6]}"


def set_cell(name: str) -> None:
    """Name the cell this process runs on its log lines (`short_tag`); a tag that shortens the name is followed by
    one line giving the whole name."""
    CellFilter.cell = short_tag(name)
    if CellFilter.cell != name:
        LOG.info(f"log lines tagged [{CellFilter.cell}] are cell {name}")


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
