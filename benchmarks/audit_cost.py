"""What the audit of each test trajectory costs beside rolling it out (issue 31's point 6: <= 10%).

For each cell given (a folder of `peglab policies`, or any cell folder), at its last mark: the eager rollout of
`--trajectories` test trajectories over `--steps` steps (the test horizon by default), and the audit's prediction of
those same trajectories (`peglab.stability.equilibrium.solve_equilibrium` on their (mu, goal)), one thread, in one
process, alternating the two `--rounds` times; medians, and their ratio. The rollout here is eager (a compiled one
is ~2x faster per step on a CPU: docs/performance.md), so the ratio against a compiled rollout is about twice
this one.

    python -m benchmarks.audit_cost CELL [CELL ...] [--trajectories 2000] [--steps 8000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch


def measure(cell_dir: str, trajectories: int, steps: int | None, rounds: int) -> dict:
    from peglab.api import load_cell
    from peglab.envs.peg.sim import sample_trajectories
    from peglab.evaluation.protocol import eval_seed
    from peglab.evaluation.rollout import rollout
    from peglab.stability.equilibrium import solve_equilibrium

    cell = load_cell(cell_dir)
    cfg = cell.config
    mark = max(cell.marks)
    policy = cell.policy(mark)
    env, integral = cfg.env, cfg.algo.integral_input
    horizon = steps or env.test_horizon
    seed = eval_seed(cfg, "train")
    traj = sample_trajectories(env, trajectories, torch.Generator().manual_seed(seed), "train", torch.device("cpu"))
    roll, audit, kinds = [], [], {}
    for _ in range(rounds):
        t0 = time.perf_counter()
        rollout(policy, env, n=trajectories, horizon=horizon, seed=seed, distribution="train", integral_input=integral,
                trajectories=traj)
        t1 = time.perf_counter()
        eq = solve_equilibrium(policy, env, traj, integral_input=integral, iters=cfg.audit.newton_iters,
                               rho_tol=cfg.audit.rho_tol)
        t2 = time.perf_counter()
        roll.append(t1 - t0)
        audit.append(t2 - t1)
        kinds = {k: eq.kinds().count(k) for k in sorted(set(eq.kinds()))}
    r, a = statistics.median(roll), statistics.median(audit)
    return {"cell": cell_dir, "mark": mark, "trajectories": trajectories, "steps": horizon, "rollout_s": round(r, 2),
            "audit_s": round(a, 3), "ratio": round(a / r, 4), "kinds": kinds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="+")
    ap.add_argument("--trajectories", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=None, help="rollout steps (default: the cell's test horizon)")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for c in args.cells:
        print(json.dumps(measure(c, args.trajectories, args.steps, args.rounds)), flush=True)


if __name__ == "__main__":
    main()
