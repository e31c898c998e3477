"""torch.compile for a cell's hot paths: `compile=auto|true|false`.

What is compiled, each once per process (a resumed cell is a new process and compiles once more):

    update      the PPO minibatch step: ClipPPOLoss forward, backward, per-seed gradient clip (peglab.learning.ppo)
    rollout     the evaluation rollout's step: the deterministic policy and the physics (peglab.evaluation.rollout)

The collection policy stays eager: compiled, a 3x32 group's collection measured slower in place
(peglab.learning.policy.collection_policy).

`auto` compiles when the run is long enough to repay the time inductor spends on its graphs: a training run
from `AUTO_MIN_EPISODES` episodes on (scale=quick and paper; never scale=tiny, 32 episodes, nor the unit tests),
an evaluation-only job (the PI baseline, generalize, `peglab evaluate`: the rollout alone) from
`AUTO_MIN_EVAL_STEPS` trajectory-steps on: compiling roughly halves a rollout step's part per trajectory but not
its fixed part, and costs seconds once, so it pays only on many long trajectories (paper's 8000; quick's 2000 and
tiny's 64 run faster eager: benchmarks/eval_compile.py, docs/performance.md). Compiled code computes the
same functions as the eager code in another float order; tests/test_compiling.py bounds the difference.

Guards: before each call of a compiled function dynamo checks its guards (every module, parameter and TensorDict
entry it read), which cost more than a 3x32 minibatch's matmuls (docs/performance.md, "Guards"). `Trusted` calls a
compiled function with full guards for a warm-up, then with `skip_guard_eval_unsafe`, which checks only the guards
that tell its cached graphs apart: safe where every later call is of the kind the warm-up's calls were (the same
modules, config and shapes), which is how each user holds one (a rollout's steps, one training run's minibatches),
never across runs.

Every compiled graph goes through `counting_backend`, which counts and logs, by the function's name, each graph
inductor builds: a cell's own (`EXPECTED_GRAPHS`), then those of other cells of the process or recompiles.
"""

from __future__ import annotations

import inspect
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from peglab.runtime import speedups

AUTO = "auto"
ALLOWED = "auto, true or false"
AUTO_MIN_EPISODES = 500  # auto compiles training runs of at least this many episodes
AUTO_MIN_EVAL_STEPS = 4000 * 8000  # and evaluation-only jobs of at least this many trajectory-steps
RECOMPILE_LIMIT = 64  # graphs dynamo keeps per compiled function


def parse(value: Any) -> str | bool:
    """`auto`, True or False; ValueError naming the key otherwise (torch-free: config validation calls it)."""
    text = str(value).strip().lower()
    if text == AUTO:
        return AUTO
    if text in ("true", "1", "yes", "on"):
        return True
    if text in ("false", "0", "no", "off"):
        return False
    raise ValueError(f"config key 'compile' = {value!r} is invalid: allowed values are {ALLOWED}")


def resolve(value: Any, *, episodes: int, trained: bool, eval_steps: int = 0) -> bool:
    """Whether a job compiles: true/false as given; auto for a training run of >= AUTO_MIN_EPISODES episodes and
    for an evaluation-only job (the PI baseline, generalize, peglab evaluate) whose rollout runs >=
    AUTO_MIN_EVAL_STEPS trajectory-steps (test trajectories x test horizon)."""
    choice = parse(value)
    if choice == AUTO:
        return episodes >= AUTO_MIN_EPISODES if trained else eval_steps >= AUTO_MIN_EVAL_STEPS
    return choice


GRAPHS: Counter[str] = Counter()  # graphs built per compiled function, this process
# the graphs each function builds by design for one cell: the update breaks at `backward()` (the loss, then the
# clip after it); the rollout builds one per trajectory count (the train and shifted tests share one). More in one
# process: another cell of a sweep (another network or batch shape) or a recompile (TORCH_LOGS=recompiles says why).
EXPECTED_GRAPHS = {"update": 2, "rollout": 1}


def _log(message: str) -> None:
    from peglab.runtime.logs import LOG

    LOG.info(message)


def counting_backend(name: str) -> Callable:
    """An inductor backend that counts (and logs) each graph it compiles for the function `name`."""

    def backend(gm, example_inputs):
        from torch._inductor.compile_fx import compile_fx

        GRAPHS[name] += 1
        start = time.perf_counter()
        out = compile_fx(gm, example_inputs)
        n, expected = GRAPHS[name], EXPECTED_GRAPHS.get(name, 1)
        what = f"graph {n} of {expected}" if n <= expected else \
            f"graph {n} of this process ({expected} per network and batch shape: another cell or a recompile)"
        _log(f"torch.compile: {name} {what} in {time.perf_counter() - start:.1f} s")
        return out

    return backend


_COMPILED: dict[tuple[Callable, str], Callable] = {}


def maybe_compile(fn: Callable, name: str, enabled: bool) -> Callable:
    """The module-level function `fn` compiled (static shapes, inductor through `counting_backend`) if `enabled`,
    else `fn` itself; compiled once per process (its wrapper is kept: a new wrapper would bring a new backend, and
    dynamo recompiles for a new backend). Modules are its arguments: dynamo guards on their structure, not on which
    objects they are, so one graph serves every cell of the same shapes."""
    if not enabled:
        return fn
    import torch

    # a sweep run by one process (Hydra's basic launcher) or a test session compiles one graph per network shape:
    # more than dynamo's default 8 per function, after which it would run eager without a word
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, RECOMPILE_LIMIT)

    if not inspect.isfunction(fn):
        raise TypeError(f"maybe_compile compiles module-level functions (modules are their arguments), not {fn!r}")
    key = (fn, name)
    if key not in _COMPILED:
        _COMPILED[key] = torch.compile(fn, backend=counting_backend(name), dynamic=False)
    return _COMPILED[key]


UNSAFE_RECOMPILE = "Recompilation triggered with skip_guard_eval_unsafe stance"


class Trusted:
    """`fn` (compiled) called with full guards for its first `warmup` calls, then trusting them (module docstring;
    the speed-up `speedups.trusted_guards`). One instance per run of calls of one kind; `fn` itself when not
    compiled.

    A trusted call that takes a path the warm-up never took (a data-dependent branch inside the compiled code, e.g.
    a loss's first clipped minibatch) makes dynamo refuse to compile under the unsafe stance: that call is made
    again with full guards, which compiles the new path, after `before_retry` undoes what the failed call left
    (the update's partial gradients); later calls trust the guards again. Without this, a 3x256 cell failed at
    episode ~70 of 3000."""

    def __init__(self, fn: Callable, warmup: int, enabled: bool = True, name: str = "",
                 before_retry: Callable[[], None] | None = None):
        # with the switch off (the plain path), dynamo's full guards on every call
        self.fn, self.warmup, self.calls = fn, warmup, 0
        self.enabled = enabled and speedups.on("trusted_guards")
        self.name, self.before_retry, self.retries = name, before_retry, 0

    def __call__(self, *args):
        if not self.enabled or self.calls < self.warmup:
            self.calls += 1
            return self.fn(*args)
        import torch

        try:
            with torch.compiler.set_stance("default", skip_guard_eval_unsafe=True):
                return self.fn(*args)
        except RuntimeError as exc:
            if UNSAFE_RECOMPILE not in str(exc):
                raise
        self.retries += 1
        _log(f"torch.compile: {self.name or 'a compiled function'} took a path its warm-up did not (a "
             f"data-dependent branch; {self.retries} so far): called again with full guards, which compiles it")
        if self.before_retry is not None:
            self.before_retry()
        return self.fn(*args)
