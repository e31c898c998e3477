"""The environment against SPEC §1-§2: specs, sampling, seeding, and the analytic stability boundaries.

The oracles run fixed linear controllers through `TaskEnv.rollout` itself: a P (or PI) gain just inside a Jury
boundary converges, just outside it fails in the predicted way (oscillation or drift).
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from conftest import defaults
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import check_env_specs

from peglab.envs.env import TaskEnv
from peglab.envs.peg.sim import PegSim, contact_force, sample_trajectories

FORCE_P_BOUND = 9.0  # (dt/tau_z)(1 + K p) < 2  <=>  K p < 9
POSITION_P_BOUND = 2 * 0.0437 / 0.002 - 1  # (dt/tau_x)(1 + p) < 2  <=>  p < 42.7


def test_check_env_specs_passes():
    check_env_specs(TaskEnv(defaults("env"), seed=0))
    check_env_specs(TaskEnv(defaults("env"), num_envs=3, seed=1, distribution="shifted", horizon=10))


def test_time_limit_truncates_and_never_terminates():
    env = TaskEnv(defaults("env"), num_envs=4, seed=0, horizon=5)
    td = env.rollout(5, break_when_any_done=False)
    assert not td["next", "terminated"].any()
    assert td["next", "truncated"][:, -1].all() and not td["next", "truncated"][:, :-1].any()
    assert torch.equal(td["next", "done"], td["next", "truncated"])


def test_training_draws_follow_the_configured_ranges():
    cfg = defaults("env")
    t = sample_trajectories(cfg, 20000, torch.Generator().manual_seed(0), "train", torch.device("cpu"))
    for key, (lo, hi) in [("K1", cfg.K1_range), ("K2", cfg.K2_range), ("K_sur", cfg.K_sur_range),
                          ("x_d", cfg.x_d_range), ("f_d", cfg.f_d_range), ("x0", cfg.x0_range),
                          ("z0", cfg.z0_range)]:
        v = t[key]
        assert lo <= v.min() and v.max() <= hi, key
        assert v.min() < lo + 0.01 * (hi - lo) and v.max() > hi - 0.01 * (hi - lo), key  # fills the range
        assert abs(float(v.mean()) - (lo + hi) / 2) < 0.02 * (hi - lo), key  # uniform
    assert (t["tau_x"] == cfg.tau_x).all() and (t["tau_z"] == cfg.tau_z).all()


def test_shifted_draws_follow_the_generalisation_protocol():
    cfg = defaults("env")
    t = sample_trajectories(cfg, 20000, torch.Generator().manual_seed(0), "shifted", torch.device("cpu"))
    assert (t["K_sur"] > 1.0).all() and t["K_sur"].max() > 55 and t["K_sur"].max() <= 62
    for key, nominal in (("tau_x", cfg.tau_x), ("tau_z", cfg.tau_z)):
        ratio = t[key] / nominal
        assert ratio.min() >= 0.5 - 1e-6 and ratio.max() <= 1.5 + 1e-6 and ratio.std() > 0.25
    assert t["K1"].abs().max() <= 0.015 + 1e-7


def test_same_seed_same_trajectories_and_different_seed_different():
    def run(seed):
        env = TaskEnv(defaults("env"), num_envs=4, seed=seed)
        torch.manual_seed(0)
        return env.rollout(50, break_when_any_done=False)

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a["next", "error"], b["next", "error"])
    assert not torch.equal(a["next", "error"], c["next", "error"])


def test_partial_reset_redraws_only_the_masked_trajectories():
    sim = PegSim(defaults("env"), 6, seed=0)
    before = {k: v.clone() for k, v in sim.traj.items()}
    sim.step(torch.full((6, 2), 1.5))
    mask = torch.tensor([True, False, True, False, False, False])
    sim.reset(mask)
    assert (sim.state.step == torch.tensor([0, 1, 0, 1, 1, 1])).all()
    assert (sim.traj["x_d"][~mask] == before["x_d"][~mask]).all()
    assert (sim.traj["x_d"][mask] != before["x_d"][mask]).all()


def test_first_step_by_hand():
    """One Euler step, the error, its integral (which includes the current error) and the reward, by hand."""
    cfg = dataclasses.replace(defaults("env"), K1_range=[0.01, 0.01], K2_range=[0.0, 0.0], K_sur_range=[10.0, 10.0],
                              x_d_range=[2.0, 2.0], f_d_range=[-1.0, -1.0], x0_range=[1.5, 1.5],
                              z0_range=[0.005, 0.005])
    sim = PegSim(cfg, 1, seed=0)
    g0 = 0.01 * torch.sin(torch.tensor(1.5))
    f0 = 10 * min(0.005 - float(g0), 0.0)
    assert torch.allclose(sim.state.error, torch.tensor([[0.5, -1.0 - f0]]))
    assert torch.allclose(sim.state.error_integral, 0.002 * sim.state.error)
    r = sim.step(torch.tensor([[2.5, -0.5]]))
    x1 = 1.5 + (0.002 / 0.0437) * (2.5 - 1.5)
    z1 = 0.005 + 0.2 * (-0.5 - 0.005)
    f1 = float(contact_force(torch.tensor(x1), torch.tensor(z1), torch.tensor(0.01), torch.tensor(0.0),
                             torch.tensor(10.0)))
    e1 = torch.tensor([2.0 - x1, -1.0 - f1])
    assert f1 < 0
    assert torch.allclose(sim.state.x, torch.tensor([x1])) and torch.allclose(sim.state.z, torch.tensor([z1]))
    assert torch.allclose(sim.state.error[0], e1, atol=1e-6)
    du = torch.tensor([2.5 - 1.5, -0.5 - 0.005])
    assert torch.allclose(r, -(e1.norm() + 0.5 * du.norm()), atol=1e-5)
    assert torch.allclose(sim.state.error_integral[0], 0.002 * (torch.tensor([0.5, -1.0 - f0]) + e1), atol=1e-7)


# ----------------------------------------------------------------------------------------------- oracles
class Linear(nn.Module):
    """u = b + kp * e + ki * sigma per channel; one row of gains per env."""

    def __init__(self, kp, ki, b):
        super().__init__()
        self.kp, self.ki, self.b = (torch.as_tensor(v, dtype=torch.float32) for v in (kp, ki, b))

    def forward(self, error, error_integral):
        return self.b + self.kp * error + self.ki * error_integral


def oracle_rollout(K_sur: float, kp, ki, b, steps=8000):
    """Design 8.1's setting: x0 = 1.5, z0 = 0.5 (out of contact), x_d = 2.5, f_d = -1."""
    cfg = dataclasses.replace(defaults("env"), K_sur_range=[K_sur, K_sur], x_d_range=[2.5, 2.5],
                              f_d_range=[-1.0, -1.0], x0_range=[1.5, 1.5], z0_range=[0.5, 0.5])
    env = TaskEnv(cfg, num_envs=len(kp), seed=0, horizon=steps)
    policy = TensorDictModule(Linear(kp, ki, b), in_keys=["error", "error_integral"], out_keys=["action"])
    td = env.rollout(steps, policy, break_when_any_done=False)
    return td["next", "error"]  # [envs, steps, 2]


def peak_to_peak(err, channel, last=200):
    tail = err[:, -last:, channel]
    return tail.max(dim=1).values - tail.min(dim=1).values


@pytest.mark.parametrize("K", [1.0, 15.0, 31.0])
def test_force_P_gain_boundary_9_over_K(K):
    p_crit = FORCE_P_BOUND / K
    kp = [[5.0, 0.95 * p_crit], [5.0, 1.05 * p_crit]]
    err = oracle_rollout(K, kp, ki=[[0.0, 0.0]] * 2, b=[[2.0, 0.0]] * 2)
    p2p = peak_to_peak(err, 1)
    assert p2p[0] < 1e-3, "0.95 x 9/K must converge"
    # 1.05 x 9/K: a sustained period-2 oscillation. Its size is set by the nonlinearity that bounds it: at
    # K = 15 and 31 the peg bounces out of contact (p2p ~1.8); at K = 1 the u_z clip at 1 bounds it first (~0.42).
    assert p2p[1] > 0.3, "1.05 x 9/K must oscillate"
    d = err[1, -200:, 1].diff()
    assert bool((d[1:] * d[:-1] < 0).all()), "the oscillation alternates every step (eigenvalue below -1)"
    # pure P on absolute commands keeps a steady force error (SPEC §2, design §3): e_f = (f_d + K g)/(1 + K p)
    assert 0.05 < float(err[0, -1, 1].abs()) < 0.15


def test_position_P_gain_boundary_42_7():
    kp = [[0.95 * POSITION_P_BOUND, 0.1], [1.05 * POSITION_P_BOUND, 0.1]]
    err = oracle_rollout(15.0, kp, ki=[[0.0, 0.0]] * 2, b=[[2.0, 0.0]] * 2, steps=3000)
    p2p = peak_to_peak(err, 0)
    assert p2p[0] < 1e-4, "0.95 x 42.7 must converge"
    assert abs(float(err[0, -1, 0]) - 0.012) < 0.002, "with the steady error of pure P (design §8.1: 0.012)"
    # 1.05 x 42.7 oscillates; the u_x clip box [1, 3] bounds it (|e_x| ~ 1 / 44.8)
    d = err[1, -200:, 0].diff()
    assert p2p[1] > 0.01 and bool((d[1:] * d[:-1] < 0).all())


def test_PI_with_the_wrong_sign_integral_gain_drifts_and_the_right_sign_converges():
    K = 15.0
    kp = [[5.0, 4.5 / K], [5.0, 4.5 / K]]
    ki = [[50.0, -0.5 / K], [50.0, 0.95 * 4500 / K]]
    err = oracle_rollout(K, kp, ki, b=[[2.0, 0.0]] * 2)
    e_f = err[:, :, 1].abs()
    assert float(e_f[0, -1]) > float(e_f[0, 4000]) > float(e_f[0, 2000]) > 0.1, "wrong-sign integral drifts"
    assert float(e_f[1, -200:].max()) < 1e-4 and float(err[1, -200:, 0].abs().max()) < 1e-4
