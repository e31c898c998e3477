"""The training collector's fused policy (policy.collection_policy) collects exactly what ProbabilisticActor would."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector

from peglab.cli import compose
from peglab.env import PegEnv
from peglab.policy import build_actor, collection_policy


def _batches(cfg, fused: bool, n: int = 2):
    torch.manual_seed(0)
    env = PegEnv(cfg.env, seed=0, device=torch.device("cpu"))
    actor = build_actor(cfg, torch.device("cpu"))
    policy = collection_policy(actor, cfg) if fused else actor
    with torch.random.fork_rng(devices=[]):  # as train.py: the collector's probe of the policy draws off-stream
        collector = Collector(env, policy, frames_per_batch=cfg.algo.frames_per_batch, total_frames=-1,
                              device=torch.device("cpu"), auto_register_policy_transforms=False)
    it = iter(collector)
    out = [next(it) for _ in range(n)]
    collector.shutdown()
    return out


@pytest.mark.parametrize("algo", ["ppo", "ppo_tc", "cppo"])
def test_fused_collection_policy_gives_the_same_batches_bit_for_bit(algo):
    cfg = compose([f"algo={algo}", "net=16"])
    plain, fused = _batches(cfg, False), _batches(cfg, True)
    for a, b in zip(plain, fused, strict=True):
        keys = sorted(map(str, a.keys(True, True)))
        assert keys == sorted(map(str, b.keys(True, True)))
        for k in a.keys(True, True):
            assert torch.equal(a[k], b[k]), k
    assert plain[0]["action_log_prob"].shape == (cfg.env.num_envs, cfg.algo.frames_per_batch // cfg.env.num_envs)
