"""The return taken apart (peglab.evaluation.returns): its parts sum to the evaluation's return, a constant command's
only action-change cost is its first step's, and the settling times read off the kept trajectories."""

from __future__ import annotations

import torch
from conftest import defaults

from peglab.algos.pi_mean import PIController
from peglab.evaluation.returns import PARTS, decompose
from peglab.evaluation.rollout import rollout


class Constant(torch.nn.Module):
    def __init__(self, u):
        super().__init__()
        self.u = torch.nn.Parameter(torch.tensor(u))

    def forward(self, e):
        return self.u.expand(len(e), 2)


def test_the_parts_sum_to_the_rollouts_return_over_the_training_horizon():
    env = defaults("env")
    pi = PIController(kp=[10.0, 0.2], ki=[239.8, 20.0], bias=[2.0, 0.0])
    out = decompose(pi, env, n=64, seed=11, distribution="train", integral_input=True)
    ref = rollout(pi, env, n=64, horizon=env.test_horizon, seed=11, distribution="train", integral_input=True)
    assert torch.equal(out["return"], ref["return_train_horizon"])
    assert torch.allclose(sum(out[p] for p in PARTS), out["return"].double(), rtol=3e-4)
    assert all(bool((out[p] <= 0).all()) for p in PARTS)


def test_a_constant_command_pays_for_its_change_once_and_its_error_every_step():
    """u_k = u for every k: the only change of command is the first, from u_-1 = (x0, z0), so du_transient =
    -w_du ||u - (x0, z0)|| (or its square) and du_steady = 0."""
    env = defaults("env")
    policy = Constant([2.0, -0.5])
    gen_seed = 5
    out = decompose(policy, env, n=32, seed=gen_seed, distribution="train", integral_input=False, trace=[0, 1])
    ref = rollout(policy, env, n=32, horizon=8, seed=gen_seed, distribution="train", integral_input=False)
    jump = torch.stack([2.0 - ref["x0"], -0.5 - ref["z0"]], -1)
    cost = jump.pow(2).sum(-1) if env.du_penalty == "squared" else jump.norm(dim=-1)
    assert torch.allclose(out["du_transient"], -env.w_du * cost.double(), rtol=1e-5)
    assert float(out["du_steady"].abs().max()) == 0.0
    assert torch.allclose(out["trace_u_x"], torch.full_like(out["trace_u_x"], 2.0))


def test_the_settling_time_is_the_first_after_which_the_error_stays_below_the_threshold():
    env = defaults("env")
    pi = PIController(kp=[10.0, 0.2], ki=[239.8, 20.0], bias=[2.0, 0.0])
    rows = list(range(8))
    out = decompose(pi, env, n=8, seed=3, distribution="train", integral_input=True, trace=rows)
    err = torch.stack([out["trace_e_x"], out["trace_e_f"]], -1).norm(dim=-1)  # [8, horizon], e_k+1 at column k
    for thr in (0.2, 0.05):
        for i in rows:
            k = round(float(out[f"settle_{thr}"][i]) / env.dt)  # the first step whose error and all later are below
            assert float(err[i, k:].max()) <= thr
            assert k == 0 or float(err[i, k - 1]) > thr
    assert bool((out["settle_0.05"] >= out["settle_0.2"]).all())
