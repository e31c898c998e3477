"""GAE as the cell configures it, on an [envs, time] batch, against a 10-line reference loop."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from peglab.jobs.train import finished_episodes
from peglab.learning.policy import build_actor, build_critic
from peglab.learning.ppo import make_loss


def reference_gae(r, v, v_next, done, terminated, gamma, lmbda):
    adv = torch.zeros_like(r)
    for i in range(r.shape[0]):
        last = 0.0
        for t in reversed(range(r.shape[1])):
            delta = r[i, t] + gamma * v_next[i, t] * (1 - terminated[i, t]) - v[i, t]
            last = delta + gamma * lmbda * (1 - done[i, t]) * last
            adv[i, t] = last
    return adv


def test_gae_matches_the_reference_loop(tiny_cfg):
    cfg = tiny_cfg("algo.gamma=0.9", "algo.lmbda=0.8")  # not TorchRL's defaults: the config must reach GAE
    torch.manual_seed(0)
    dev = torch.device("cpu")
    critic = build_critic(cfg, dev)
    _, gae = make_loss(cfg, build_actor(cfg, dev), critic)
    n, T = 3, 7
    obs = {k: torch.randn(n, T, 2) for k in ("error", "error_integral")}
    nxt = {k: torch.randn(n, T, 2) for k in ("error", "error_integral")}
    done = torch.zeros(n, T, 1, dtype=torch.bool)
    terminated = torch.zeros_like(done)
    done[0, 3] = True  # a time-limit truncation mid-batch: bootstrap, but do not carry across it
    done[1, 5] = terminated[1, 5] = True  # a true termination: no bootstrap
    reward = torch.randn(n, T, 1)
    td = TensorDict({**obs, "next": TensorDict({**nxt, "reward": reward, "done": done, "terminated": terminated,
                                                "truncated": done & ~terminated}, [n, T])}, [n, T])
    with torch.no_grad():
        gae(td)
        v = critic(td.clone())["state_value"].squeeze(-1)
        v_next = critic(td["next"].clone())["state_value"].squeeze(-1)
    expected = reference_gae(reward.squeeze(-1), v, v_next, done.squeeze(-1).float(),
                             terminated.squeeze(-1).float(), 0.9, 0.8)
    assert torch.allclose(td["advantage"].squeeze(-1), expected, atol=1e-5)
    assert torch.allclose(td["value_target"].squeeze(-1), expected + v, atol=1e-5)


def test_finished_episode_returns_by_hand():
    running = torch.tensor([10.0, 0.0])
    reward = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0]])
    done = torch.tensor([[False, True, False, False], [False, False, False, True]])
    returns = finished_episodes(reward, done, running)
    assert returns == [13.0, 4.0]  # env 0 ends at t=1 (10 + 1 + 2), env 1 at t=3 (4 ones)
    assert running.tolist() == [7.0, 0.0]  # env 0 carries 3 + 4 into its next episode
