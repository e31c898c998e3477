"""The gain landscape of the paper's Fig. 1(a), made real: a PI force controller over a grid of (p, q) gains.

For each grid point, the expected return over the training distribution (first `train_horizon` steps, the
training objective) and the fraction of trajectories that do not end at the goal, from deterministic rollouts.
Every grid row (one integral gain q, all proportional gains p) is one batched simulation, with the same
trajectories repeated for every p (common random numbers). The position channel keeps the PI baseline's gains.
The raw grid goes to `landscape_points.csv`; the aggregator draws the figure from it.
"""

from __future__ import annotations

from pathlib import Path

import torch

from peglab import names
from peglab.algos.pi_mean import PIController
from peglab.cells.store import Table, atomic_write, now
from peglab.config import RunConfig
from peglab.envs.peg.sim import sample_trajectories
from peglab.evaluation.rollout import rollout
from peglab.runtime.device import resolve_device
from peglab.runtime.threads import cell_threads, torch_threads

POINT_COLUMNS = ("p", "q", "trajectories", "mean_return", "frac_final_error_gt_0.2", "frac_unsettled")
UNSETTLED = 1e-3  # final error above this: the trajectory did not settle at the goal


def linspace(lo_hi: list[float], n: int) -> torch.Tensor:
    return torch.linspace(float(lo_hi[0]), float(lo_hi[1]), n, dtype=torch.float64)


def run_landscape(cfg: RunConfig, out_dir: Path | str, *, parallel_cells: int = 1) -> Path:
    """Compute the grid into `out_dir/landscape_points.csv` (resumable row by row); returns its path.

    Batched rollouts only: `threads=auto` uses this job's share of the cores, as a cell's evaluation does."""
    if cfg.algo.pi is None:
        raise ValueError("config key 'algo' must be pi for the landscape (its position gains are used)")
    threads = cell_threads(cfg.threads, width=0, parallel_cells=parallel_cells).evaluate
    with torch_threads(threads):
        return _run_landscape(cfg, Path(out_dir))


def _run_landscape(cfg: RunConfig, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.device)
    L = cfg.landscape
    ps, qs = linspace(L.p_range, L.n_p), linspace(L.q_range, L.n_q)
    table = Table(out / names.LANDSCAPE_POINTS_FILE, POINT_COLUMNS)
    done_q = {round(float(r["q"]), 9) for r in table.read()}
    gen = torch.Generator(device=device).manual_seed(cfg.eval_seed)
    draws = sample_trajectories(cfg.env, L.trajectories, gen, "train", device)
    traj = {k: v.repeat(L.n_p) for k, v in draws.items()}  # trajectory j of every p is the same draw
    g = cfg.algo.pi
    n = L.n_p * L.trajectories
    kp = torch.tensor([g.kp[0], 0.0], device=device).repeat(n, 1)
    kp[:, 1] = ps.to(device, torch.float32).repeat_interleave(L.trajectories)
    for q in qs.tolist():
        if round(q, 9) in done_q:
            continue
        ki = torch.tensor([g.ki[0], q], device=device, dtype=torch.float32).repeat(n, 1)
        policy = PIController(kp, ki, g.bias).to(device)  # per-trajectory gains: one grid row in one batch
        res = rollout(policy, cfg.env, n=n, horizon=cfg.env.test_horizon, seed=cfg.eval_seed, distribution="train",
                      integral_input=True, final_window=cfg.final_window, device=device, trajectories=traj)
        ret = res[names.RETURN_TRAIN_HORIZON].view(L.n_p, L.trajectories)
        err = res[names.FINAL_ERROR].view(L.n_p, L.trajectories)
        table.append((float(p), q, L.trajectories, float(ret[i].mean()), float((err[i] > 0.2).double().mean()),
                      float((err[i] > UNSETTLED).double().mean())) for i, p in enumerate(ps.tolist()))
    atomic_write(out / names.DONE_FILE, now() + "\n")
    return table.path
