"""The training hot path's shortcuts give exactly TorchRL's numbers: the fused collection policy
(policy.collection_policy) collects what ProbabilisticActor would, and PegPPOLoss computes what ClipPPOLoss does."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss

from peglab.cli import compose
from peglab.envs.env import TaskEnv
from peglab.learning.policy import build_actor, build_critic, collection_policy, noise_generator
from peglab.learning.ppo import loss_keys, make_loss


def _batches(cfg, fused: bool, n: int = 2):
    torch.manual_seed(0)
    env = TaskEnv(cfg.env, seed=0, device=torch.device("cpu"))
    actor = build_actor(cfg, torch.device("cpu"))
    gen = noise_generator(0, torch.device("cpu"))  # the global stream from here on, as the plain actor draws it
    policy = collection_policy(actor, cfg, [gen]) if fused else actor
    # as peglab/jobs/train.py: the collector's probe of the policy draws off-stream
    state = gen.get_state()
    with torch.random.fork_rng(devices=[]):
        collector = Collector(env, policy, frames_per_batch=cfg.algo.frames_per_batch, total_frames=-1,
                              device=torch.device("cpu"), auto_register_policy_transforms=False)
    gen.set_state(state)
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


@pytest.mark.parametrize("algo,extra", [("ppo", []), ("ppo_tc", []), ("cppo", []),
                                        ("ppo_tc", ["algo.entropy_coeff=0.01"])])
def test_peg_ppo_loss_equals_clip_ppo_loss_bit_for_bit(algo, extra):
    """Same objective, critic loss, statistics and gradients as TorchRL's ClipPPOLoss built with the same arguments,
    on a collected batch with GAE, after a few updates have moved the policy off the behaviour policy."""
    cfg = compose([f"algo={algo}", "net=16", *extra])
    batch = _batches(cfg, True, n=1)[0]
    torch.manual_seed(1)
    actor, critic = build_actor(cfg, torch.device("cpu")), build_critic(cfg, torch.device("cpu"))
    ours, gae = make_loss(cfg, actor, critic)
    assert type(ours).__name__ == "PegPPOLoss"
    with torch.no_grad():
        gae(batch)
    theirs = ClipPPOLoss.__new__(ClipPPOLoss)  # the same instance state, TorchRL's own forward
    theirs.__dict__ = ours.__dict__
    flat = batch.reshape(1, -1).select(*loss_keys(ours))  # a group of one: [1, frames]
    optim = torch.optim.SGD([*actor.parameters(), *critic.parameters()], lr=1e-2)
    for step in range(4):
        mb = flat[:, step * 256:(step + 1) * 256]
        results = []
        for loss in (ours, theirs):
            optim.zero_grad()
            out = loss(mb)
            sum(v.mean() for k, v in out.items() if k.startswith("loss_")).backward()
            results.append((out, [p.grad.clone() for p in (*actor.parameters(), *critic.parameters())]))
        (a, ga), (b, gb) = results
        assert sorted(a.keys()) == sorted(b.keys())
        for k in a.keys():
            assert torch.equal(a[k], b[k]), k
        for x, y in zip(ga, gb, strict=True):
            assert torch.equal(x, y)
        optim.step()  # move the policy so the ratios, clipping and KL are not trivial
    assert float(a["clip_fraction"]) > 0 or float(a["kl_approx"]) != 0
