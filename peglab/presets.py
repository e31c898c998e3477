"""The paper's presets as grids of arms (torch-free): each preset's (algo, net) grid read from
`conf/experiment/<name>.yaml` (`hydra.sweeper.params`), as `Arm`s, the unit the report compares. The runner
(`peglab reproduce`) and the aggregator both read it here."""

from __future__ import annotations

from dataclasses import dataclass

import yaml
from omegaconf import OmegaConf

from peglab import conf_dir
from peglab.config import NetConfig

CONF_DIR = conf_dir()


@dataclass(frozen=True)
class Arm:
    """One (algo, actor width, critic width, variant): a line of a figure; seeds are its replicates. The variant
    is what the arm's cells override beyond what every cell of the folder shares (`Pool.common`), e.g.
    `algo.lr=0.0003`: a `-m algo.lr=1e-4,3e-4` sweep gives two arms."""

    algo: str
    actor: int
    critic: int
    variant: str = ""

    @property
    def label(self) -> str:
        net = f"3x{self.actor}" if self.actor == self.critic else f"3x{self.actor}/3x{self.critic}"
        return f"{self.algo} {net}" + (f" [{self.variant}]" if self.variant else "")


def _net_option(option: str) -> tuple[int, int]:
    """(actor, critic) of a net option, typed by the schema (`critic: ${.actor}` resolves as Hydra resolves it)."""
    node = OmegaConf.merge(OmegaConf.structured(NetConfig), OmegaConf.load(CONF_DIR / "net" / f"{option}.yaml"))
    return int(node.actor), int(node.critic)


def _options(value: object) -> list[str]:
    return [v.strip().strip("'\"") for v in str(value).split(",") if v.strip()]


def preset_arms(experiment: str) -> list[Arm]:
    """The (algo, net) grid of a preset, in its order."""
    params = yaml.safe_load((CONF_DIR / "experiment" / f"{experiment}.yaml").read_text())["hydra"]["sweeper"]["params"]
    return [Arm(a, *_net_option(n)) for a in _options(params["algo"]) for n in _options(params["net"])]
