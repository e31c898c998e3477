"""The Hydra launcher's view of this process: a multirun or not, and how many cells run at once on this machine."""

from __future__ import annotations

from hydra.core.hydra_config import HydraConfig


def _in_multirun() -> bool:
    from hydra.types import RunMode

    return HydraConfig.get().mode == RunMode.MULTIRUN


def parallel_cells() -> int:
    """How many cells run at once on this machine, read from the Hydra launcher; `threads=auto` gives each cell its
    share of the cores. One for a single run and for the basic launcher (cells one after the other); joblib's
    `n_jobs` (-1: all cores, -2: all but one, as joblib counts); one for SLURM, whose job sees only its own
    allocation (peglab.runtime.threads.usable_cores); as many as cores (one thread each) for submitit_local and
    others."""
    from peglab.runtime.threads import usable_cores

    if not _in_multirun():
        return 1
    launcher = HydraConfig.get().launcher
    target = str(launcher.get("_target_", ""))
    cores = usable_cores()
    if target.endswith(".BasicLauncher"):
        return 1
    if target.endswith(".JoblibLauncher"):
        n_jobs = launcher.get("n_jobs")
        n = 1 if n_jobs is None else int(n_jobs)
        return max(1, cores + 1 + n if n < 0 else n)
    if target.endswith(".SlurmLauncher"):
        return 1
    return cores
