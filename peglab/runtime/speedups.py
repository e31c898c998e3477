"""The speed-ups of peglab's training and evaluation, each behind a named switch with its plain path beside it.

    python -m peglab speedups.fused_adam=false            one speed-up off: its plain path runs instead
    python -m peglab speedups=plain compile=false         every one off (conf/speedups/plain.yaml)

Every switch is on by default (speedups=fast: what every cell written before the switches existed ran). Each one changes
how a step is computed, never what: its plain path is the textbook or library call, the speed-up the same function in
fewer calls or kernels. `exact` switches give the very same bits on and off (tests/test_speedups.py trains with each one
off, but `trusted_guards` which acts only compiled, and compares the tables and weights bit for bit); the others compute
the same formula in another float order (compared to rounding there), as `compile` does. So, like `compile`, they are
how a cell runs, not what it computes: they never split a cell (peglab.cells.identity) and a run may resume with other
ones (peglab.cells.store.RUNTIME_KEYS). `make bench` measures each one on and off (benchmarks/switches.py; the numbers:
docs/performance.md).

`compile` (a top-level key: peglab.runtime.compiling) is the one speed-up with a choice of `auto`; the switches below
sit beside it. The job sets the switches of its config for the process while it runs (`applied`, in
peglab.jobs.group.run_group, the evaluation and re-audit of a cell on disk); a resumed run's Adam takes this run's
kernel, not the checkpoint's (peglab.jobs.train.start_group); code that builds a network, a loss or an env reads them
(`on`) when it builds, the monotone nets' cache and the tanh when they run. Torch-free.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class Switch:
    name: str
    where: str  # the module that reads the switch (tests/test_speedups.py checks it), under peglab/
    plain: str  # what `false` runs instead (benchmarks/switches.py's table)
    exact: bool  # the same bits on and off (else the same formula in another float order)


SWITCHES = (  # what each one speeds up: its comment in conf/speedups/fast.yaml
    Switch("fused_adam", "learning/ppo.py", "torch.optim.Adam's default step (a loop over the parameters on a CPU)",
           exact=False),
    Switch("head_log_prob", "learning/ppo.py",
           "ClipPPOLoss's own log-prob through ProbabilisticActor.get_dist", exact=True),
    Switch("shared_loss_params", "learning/ppo.py", "TorchRL's default: a functional copy of the parameters "
           "(`functional=True`; the loss then takes TorchRL's log-prob path too)", exact=True),
    Switch("no_explained_variance", "learning/ppo.py",
           "TorchRL's default: the explained variance computed each minibatch",
           exact=True),
    Switch("trusted_guards", "runtime/compiling.py",
           "dynamo's full guards on every call (only with compile)", exact=True),
    Switch("untracked_trajectories", "jobs/train.py", "TorchRL's default: ('collector', 'traj_ids') each step",
           exact=True),
    Switch("fused_exploration", "learning/policy.py", "TensorDictModule of the Gaussian head, then IndependentNormal's "
           "log_prob of the noisy action (each seed's noise from its own generator either way)", exact=True),
    Switch("batched_matmuls", "learning/replicas.py",
           "`torch.func.vmap` of the solo module (`StackedModule`; under vmap "
           "C-PPO's weight cache is idle and the sigmoid tanh runs through its vmap rule)", exact=True),
    Switch("weight_cache", "algos/cppo_mean.py", "C-PPO's softplus of the weights at every call", exact=True),
    Switch("sigmoid_tanh", "learning/activations.py", "torch.tanh", exact=False),
    Switch("unchecked_tensordicts", "envs/env.py", "TensorDict(...) with its per-key checks", exact=True),
)
NAMES = tuple(s.name for s in SWITCHES)
BY_NAME = {s.name: s for s in SWITCHES}

Speedups = dataclasses.make_dataclass("Speedups", [(n, bool, dataclasses.field(default=True)) for n in NAMES])
Speedups.__module__ = __name__  # pickles (and reads) as peglab.runtime.speedups.Speedups
Speedups.__doc__ = "The `speedups` section of a config: one boolean per `SWITCHES` entry, true = the speed-up."


def all_off() -> Speedups:
    """Every switch off: the plain path throughout."""
    return Speedups(**dict.fromkeys(NAMES, False))


def only_off(name: str) -> Speedups:
    """Every switch on but `name`."""
    return dataclasses.replace(Speedups(), **{check_name(name): False})


def check_name(name: str) -> str:
    if name not in BY_NAME:
        raise ValueError(f"config key 'speedups.{name}' does not exist: the switches are {', '.join(NAMES)}")
    return name


def off(s) -> list[str]:
    """The switches a config's `speedups` turns off, in `SWITCHES` order (what provenance.json records)."""
    return [n for n in NAMES if not getattr(s, n)]


_ACTIVE = [Speedups()]  # the switches in force in this process: the innermost `applied`


def active() -> Speedups:
    """The switches in force (a hot path reads its field: `active().sigmoid_tanh`)."""
    return _ACTIVE[-1]


def on(name: str) -> bool:
    """Whether the speed-up `name` is in force."""
    return bool(getattr(_ACTIVE[-1], check_name(name)))


@contextlib.contextmanager
def applied(s) -> Iterator[None]:
    """Within: the switches of `s` (a `Speedups`, or a mapping of some of them) are in force."""
    if not isinstance(s, Speedups):
        s = dataclasses.replace(_ACTIVE[-1], **{check_name(k): bool(v) for k, v in dict(s).items()})
    _ACTIVE.append(s)
    try:
        yield
    finally:
        _ACTIVE.pop()
