"""Where peglab's own files are (torch-free, Hydra-free, a leaf): the config tree, `CONF_DIR`."""

from __future__ import annotations

from pathlib import Path


def conf_dir() -> Path:
    """The config tree Hydra composes: the copy an installed wheel carries (peglab/conf/), else the repo's conf/
    (a checkout or an editable install: the source the repo edits)."""
    here = Path(__file__).resolve().parent
    installed = here / "conf"
    return installed if (installed / "config.yaml").is_file() else here.parent / "conf"


CONF_DIR = conf_dir()  # read once; Hydra's calls take it as str(CONF_DIR)
