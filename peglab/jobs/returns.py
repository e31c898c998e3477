"""Every cell's return taken apart (`peglab returns`, issue 33): per test trajectory, the error and action-change
parts of its return over the training horizon, in the first second and after, and its settling times
(peglab.evaluation.returns), and the whole of one typical trajectory per cell (the one whose return is the median),
written as tidy files for the aggregator (peglab.aggregate.returns tabulates and draws them).

The trajectories are the evaluation's draws (`eval_seed`), so every cell is taken apart on the same ones; with n
equal to the cell's scale.eval_trajectories they are its eval.csv's (`traj` the same index).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from peglab.algos import spec
from peglab.api import load_cell
from peglab.cells.atomic import atomic_write
from peglab.config import Job
from peglab.envs.peg.sim import PegSim
from peglab.evaluation.activity import CHANNELS, slope_activity, visited_states
from peglab.evaluation.protocol import audit_bounds, eval_seed
from peglab.evaluation.returns import PARTS, TRACE, decompose
from peglab.learning.policy import gaussian_head
from peglab.names import SETTLE_COLUMNS
from peglab.runtime.threads import cell_threads, torch_threads

RETURNS_FILE, TRACE_FILE, ACTIVITY_FILE = "returns.csv", "returns_trace.csv", "activity.csv"
KEYS = ("cell", "algo", "net_actor", "net_critic", "seed", "mark", "distribution")
RETURN_COLUMNS = (*KEYS, "traj", *PARTS, "return", *SETTLE_COLUMNS)
TRACE_COLUMNS = (*KEYS, "traj", "t", *TRACE, "x_d", "f_d")
ACTIVITY = tuple(f"{m}_{c}" for c in CHANNELS for m in ("at_h_lo", "at_h_hi", "slope"))
ACTIVITY_COLUMNS = (*KEYS, "states", "n_states", *ACTIVITY)
ACTIVITY_TRAJECTORIES = 200  # trajectories per mark and kind of state (x 200 kept states each)


def _key(cell, mark: int, distribution: str) -> tuple:
    """The KEYS of one cell's rows."""
    cfg = cell.config
    return cell.path.name, cfg.algo.name, cfg.net.actor, cfg.net.critic, cfg.seed, mark, distribution


def cell_returns(cell_dir: Path | str, *, mark: int | None, n: int, distribution: str = "train",
                 device: str = "cpu", threads: int | str = "auto") -> tuple[list[tuple], list[tuple]]:
    """(rows of RETURN_COLUMNS, rows of TRACE_COLUMNS) of one cell at `mark` (None: its last; an untrained
    policy, PI: as built, mark 0) on n test trajectories of `distribution`, with `threads` torch threads (as the
    config key: auto is one below 1000 trajectories, as the evaluation's rollout)."""
    cell = load_cell(cell_dir)
    cfg = cell.config
    if not spec(cfg.algo.name).trained:
        mark = 0
    elif not cell.marks:
        raise ValueError(f"{cell.path} has no checkpoint to take apart")
    elif mark is None:
        mark = max(cell.marks)
    elif mark not in cell.marks:
        raise ValueError(f"{cell.path} has no checkpoint at mark={mark}: its marks are {cell.marks}")
    policy = cell.policy(mark or None, device=device)
    draws = PegSim(cfg.env, n, seed=eval_seed(cfg, distribution), distribution=distribution, device=device).traj
    kw = dict(seed=0, distribution=distribution, integral_input=cfg.algo.integral_input, device=device)
    width = max(cfg.net.actor, cfg.net.critic)
    with torch_threads(cell_threads(threads, width=width, eval_trajectories=n).rollouts):
        out = decompose(policy, cfg.env, n=n, trajectories=draws, **kw)
        typical = int(out["return"].argsort()[n // 2])  # the median return's trajectory, rolled again alone
        traced = decompose(policy, cfg.env, n=1, trajectories={k: v[typical:typical + 1] for k, v in draws.items()},
                           trace=[0], **kw)
    key = _key(cell, mark, distribution)
    cols = [out[c].tolist() for c in RETURN_COLUMNS[len(KEYS) + 1:]]
    rows = [(*key, i, *values) for i, values in enumerate(zip(*cols, strict=True))]
    goal = (float(out["x_d"][typical]), float(out["f_d"][typical]))
    series = [traced[f"trace_{c}"][0].tolist() for c in TRACE]
    trace = [(*key, typical, (k + 1) * cfg.env.dt, *values, *goal)
             for k, values in enumerate(zip(*series, strict=True))]
    return rows, trace


def cell_activity(cell_dir: Path | str, *, distribution: str = "train", device: str = "cpu",
                  threads: int | str = "auto") -> list[tuple]:
    """Rows of ACTIVITY_COLUMNS for a certified cell (C-PPO) at each of its marks: where its slopes sit against
    its own bounds on the deterministic policy's test states (`states` = test, the evaluation's draws) and on the
    stochastic policy's training states (`training`: the mean plus its exploration noise at that mark, on the
    training distribution, drawn from the cell's seed); none for a cell whose algorithm certifies nothing."""
    cell = load_cell(cell_dir)
    cfg = cell.config
    if spec(cfg.algo.name).certified is None:
        return []
    bounds, n = audit_bounds(cfg), ACTIVITY_TRAJECTORIES
    width = max(cfg.net.actor, cfg.net.critic)
    rows = []
    with torch_threads(cell_threads(threads, width=width, eval_trajectories=n).rollouts):
        for mark in cell.marks:
            head = gaussian_head(cell.policy(mark, deterministic=False, device=device))  # one load: mean and std
            policy, std = head.mean, head.log_std.detach().exp()
            kinds = (("test", eval_seed(cfg, distribution), distribution, None),
                     ("training", cfg.seed, "train", std))
            for kind, seed, dist, noise in kinds:
                S = visited_states(policy, cfg.env, n=n, seed=seed, distribution=dist,
                                   integral_input=cfg.algo.integral_input, noise_std=noise, device=device)
                act = slope_activity(policy, S, bounds, integral_input=cfg.algo.integral_input)
                rows.append((*_key(cell, mark, dist), kind, len(S), *(act[a] for a in ACTIVITY)))
    return rows


def _write(path: Path, columns: tuple[str, ...], rows: list[tuple]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(columns)
    w.writerows(rows)
    atomic_write(path, buf.getvalue())


def write_returns(cells: list[Path], out_dir: Path, *, mark: int | None, n: int, distribution: str = "train",
                  device: str = "cpu", threads: int | str = "auto") -> tuple[Path, Path, Path]:
    """Take every training cell (and PI) apart into out_dir/RETURNS_FILE and TRACE_FILE, and the certified ones'
    slope activity at each of their marks into ACTIVITY_FILE (each written anew, whole); generalization cells,
    which hold no policy of their own, are left out."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, trace, activity = [], [], []
    for cell in cells:
        if load_cell(cell).config.job != Job.cell:  # a generalization cell evaluates another cell's checkpoint
            continue
        r, t = cell_returns(cell, mark=mark, n=n, distribution=distribution, device=device, threads=threads)
        rows += r
        trace += t
        activity += cell_activity(cell, distribution=distribution, device=device, threads=threads)
    paths = out_dir / RETURNS_FILE, out_dir / TRACE_FILE, out_dir / ACTIVITY_FILE
    _write(paths[0], RETURN_COLUMNS, rows)
    _write(paths[1], TRACE_COLUMNS, trace)
    _write(paths[2], ACTIVITY_COLUMNS, activity)
    return paths
