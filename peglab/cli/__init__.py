"""The command line: `peglab [overrides]` (or `python -m peglab`), and its subcommands. The only layer that knows
Hydra.

One command, two kinds of arguments: `peglab aggregate|status|evaluate|audit|knobs|reproduce ...` runs a subcommand
(each with its own `--help`), anything else is Hydra's (overrides `key=value`, `-m`, `--cfg job`); `peglab --help`
is peglab's own (peglab.cli.help: the groups, every key with its YAML comment, the subcommands). One entry
point to learn and to put on a cluster's PATH; no override can be mistaken for a subcommand (overrides hold `=` or start
with `-`, `+` or `~`); `python -m peglab.aggregate` and the other modules keep working as aliases.

Hydra composes `conf/` onto the typed schema (`peglab.config.RunConfig`), the result is validated, and the cell
runs in the folder Hydra chose (`hydra.run.dir`, or the sweep's subdir with `-m`).
"""

from __future__ import annotations

from peglab.cli.compose import compose, quote_numeric_choices
from peglab.cli.errors import one_line
from peglab.cli.folders import cell_dir
from peglab.cli.main import entry, main
from peglab.locations import CONF_DIR

__all__ = ["CONF_DIR", "cell_dir", "compose", "entry", "main", "one_line", "quote_numeric_choices"]
