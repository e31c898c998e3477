"""Issue 33: the return of C-PPO's linear members, u_c = b_c + h_c (e_c + lam_c sigma_c) (design A with a linear H,
inside C-PPO's certified set when h_lo <= h_c <= h_hi and lam_c is the nominal 1/(tau_c - dt)), over a grid of
slopes, integral ratios and the height bias b_z, on the 500 test trajectories every `peglab returns` row of this
issue is taken on (the evaluation's training-distribution draws, traj = their index), over the training horizon.
Then the same controllers' return under Gaussian command noise of PPO's exploration sizes (the stochastic policy's
return, what PPO's training curve reports).

    .venv/bin/python docs/results/cppo-return/scan.py OUT_DIR     # ~1 min, one thread

Writes OUT_DIR/scan.csv (one row per controller: mean return, its parts, settled fractions) and
OUT_DIR/scan_noise.csv (return per noise std)."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import pandas as pd
import torch
from torch import nn

from peglab.algos.pi_mean import PIController
from peglab.cli import compose
from peglab.envs.peg.sim import PegSim
from peglab.evaluation.protocol import eval_seed
from peglab.evaluation.returns import PARTS, decompose

N = 500
COLUMNS = ("h_x", "lam_x_rel", "h_z", "lam_z_rel", "b_z")
GRID = list(itertools.product([0.5, 2.0, 8.0], [1.0], [0.001, 0.01, 0.03, 0.1, 0.2], [0.1, 0.3, 1.0, 1.2],
                              [0.0, 0.5, 1.0, 1.65]))
NOISE_GRID = list(itertools.product([0.5, 2.0], [1.0], [0.01, 0.2], [1.0], [0.0, 1.65]))
NOISE_STD = (0.0, 0.05, 0.3, 1.0)  # PPO's exploration std: 1 at init (log_std 0), ~0.002-0.03 at episode 2000


class Noisy(nn.Module):
    def __init__(self, mean: nn.Module, std: float):
        super().__init__()
        self.mean, self.std = mean, std

    def forward(self, *inputs):
        u = self.mean(*inputs)
        return u + self.std * torch.randn_like(u)


def controllers(grid, env, n: int) -> PIController:
    lam = torch.tensor([1 / (env.tau_x - env.dt), 1 / (env.tau_z - env.dt)])
    kp = torch.tensor([[hx, hz] for hx, _, hz, _, _ in grid])
    ki = kp * lam * torch.tensor([[lx, lz] for _, lx, _, lz, _ in grid])
    bias = torch.tensor([[2.0, bz] for *_, bz in grid])  # b_x = 2: cppo's initial one (the integral does the rest)
    return PIController(*(t.repeat_interleave(n, 0) for t in (kp, ki, bias)))


def roll(policy: nn.Module, grid, env, draws) -> dict[str, torch.Tensor]:
    traj = {k: v.repeat(len(grid)) for k, v in draws.items()}
    return decompose(policy, env, n=N * len(grid), seed=0, distribution="train", integral_input=True,
                     trajectories=traj)


def main(out: Path) -> None:
    torch.set_num_threads(1)
    cfg = compose(["algo=cppo"])
    env = cfg.env
    draws = PegSim(env, N, seed=eval_seed(cfg, "train"), distribution="train").traj  # the evaluation's draws
    res = roll(controllers(GRID, env, N), GRID, env, draws)
    rows = []
    for i, g in enumerate(GRID):
        part = slice(i * N, (i + 1) * N)
        rows.append({**dict(zip(COLUMNS, g, strict=True)), "return": float(res["return"][part].mean()),
                     **{p: float(res[p][part].mean()) for p in PARTS},
                     "settled_0.2": float(torch.isfinite(res["settle_0.2"][part]).float().mean()),
                     "settle_0.2_median_s": float(res["settle_0.2"][part].median())})
    out.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(out / "scan.csv", index=False, float_format="%.6g")
    torch.manual_seed(0)
    noisy = []
    for std in NOISE_STD:
        r = roll(Noisy(controllers(NOISE_GRID, env, N), std), NOISE_GRID, env, draws)["return"].view(-1, N).mean(1)
        noisy += [{**dict(zip(COLUMNS, g, strict=True)), "noise_std": std, "return": float(v)}
                  for g, v in zip(NOISE_GRID, r.tolist(), strict=True)]
    pd.DataFrame(noisy).to_csv(out / "scan_noise.csv", index=False, float_format="%.6g")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
