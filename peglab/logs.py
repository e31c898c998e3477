"""Logging: every line names its cell (`[time][<cell>][LEVEL] message`); in a cell run by the command line,
Hydra's job logging (conf/config.yaml `hydra.job_logging`) sends the lines to the console (stderr) and to the
cell's own `peglab.log`. Outside the command line (tests, notebooks) the `peglab` logger follows Python's
defaults; nothing here configures handlers."""

from __future__ import annotations

import logging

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
