"""Whether an evaluation rollout is faster compiled or eager, compile time included: the rule behind
`compile=auto` for evaluations (peglab.runtime.compiling.resolve) and the rollout's thread rule
(peglab.runtime.threads).

For each test-trajectory count, in a fresh process each (inductor's compile is paid once per process and shape):
the eager rollout over `--steps` steps, and the compiled one (its compile, then the same steps), of a 3x32 ppo_tc
policy as built on the train distribution. The per-step cost is constant over a rollout (the same batch each
step), so the seconds of a full test horizon are the measured per-step cost times the horizon, plus the compile.
Run side by side in one round, medians over `--rounds`:

    python -m benchmarks.eval_compile [--sizes 8,64,512] [--steps 2000] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

CHILD = r"""
import json, sys, time, torch
from peglab.api import compose
from peglab.cells.checkpoints import policy_at
from peglab.learning.policy import mean_module
from peglab.evaluation.rollout import rollout
n, steps, compiled, threads = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1", int(sys.argv[4])
torch.set_num_threads(threads)
cfg = compose(["scale=tiny", "algo=ppo_tc", "net=32", "threads=1"])
policy = mean_module(policy_at(cfg, None, torch.device("cpu")))
kw = dict(n=n, seed=1, distribution="train", integral_input=cfg.algo.integral_input, compile=compiled)
t0 = time.perf_counter()
rollout(policy, cfg.env, horizon=5, **kw)  # the compile (or eager's first-call costs)
t1 = time.perf_counter()
rollout(policy, cfg.env, horizon=steps, **kw)
t2 = time.perf_counter()
print(json.dumps({"first": t1 - t0, "per_step": (t2 - t1) / steps}))
"""


def measure(n: int, steps: int, compiled: bool, threads: int) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(steps), "1" if compiled else "0", str(threads)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.eval_compile", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="8,64,512,2000,8000", help="test-trajectory counts (8,64,512,2000,8000)")
    p.add_argument("--threads", default="1,2", help="torch thread counts (1,2)")
    p.add_argument("--steps", type=int, default=1000, help="rollout steps timed per run (1000)")
    p.add_argument("--horizon", type=int, default=8000, help="the test horizon the totals are for (8000)")
    p.add_argument("--rounds", type=int, default=2, help="rounds, medians over them (2)")
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    thread_counts = [int(t) for t in args.threads.split(",")]
    runs: dict[tuple[int, bool, int], list[dict]] = {}
    for _ in range(args.rounds):
        for n in sizes:
            for t in thread_counts:
                for compiled in (False, True):
                    runs.setdefault((n, compiled, t), []).append(measure(n, args.steps, compiled, t))
    print(f"| trajectories | threads | eager ms/step | compiled ms/step | compile s | eager s ({args.horizon} "
          "steps) | compiled s (compile included) | faster |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    for n in sizes:
        for t in thread_counts:
            med = {c: {k: statistics.median(r[k] for r in runs[(n, c, t)]) for k in ("first", "per_step")}
                   for c in (False, True)}
            eager = med[False]["first"] + med[False]["per_step"] * args.horizon
            comp = med[True]["first"] + med[True]["per_step"] * args.horizon
            print(f"| {n} | {t} | {1e3 * med[False]['per_step']:.3f} | {1e3 * med[True]['per_step']:.3f} | "
                  f"{med[True]['first']:.1f} | {eager:.1f} | {comp:.1f} | {'compiled' if comp < eager else 'eager'} |",
                  flush=True)


if __name__ == "__main__":
    main()
