"""C-PPO's monotone nets keep their derived weights (softplus, path sum) between calls that record no graph
(`peglab.algos.cppo_mean.WeightCache`): the outputs must be the very numbers a fresh computation gives, before and
after every way the parameters change, and a whole C-PPO group must write byte-identical tables with it and
without it."""

from __future__ import annotations

import dataclasses
import hashlib

import torch
from conftest import TINY

from peglab import names
from peglab.algos import cppo_mean
from peglab.algos.cppo_mean import MonotoneMLP1D, StackedConstrainedMean
from peglab.algos.cppo_mean import build as constrained_mean
from peglab.cli import compose
from peglab.config import solo
from peglab.jobs import run_group
from peglab.learning.frozen import frozen_weights
from peglab.runtime import speedups


def uncached(module, *inputs):
    with speedups.applied({"weight_cache": False}):
        return module(*inputs)


@torch.no_grad()
def test_cached_weights_give_the_fresh_numbers_and_each_scope_derives_them_again():
    torch.manual_seed(0)
    net = MonotoneMLP1D((8, 8), in_scale=5.0)
    r = torch.randn(16)
    fresh = uncached(net, r)
    net(r)
    assert net._weights._key is None  # outside a frozen scope nothing is kept
    with frozen_weights():
        assert torch.equal(net(r), fresh) and torch.equal(net(r), fresh)  # derived once, then reused
        key = net._weights._key
        assert key is not None
        with frozen_weights():  # a nested scope is the same scope
            net(r)
            assert net._weights._key == key

    opt = torch.optim.Adam(net.parameters(), lr=0.1, fused=True)  # training's: its step bumps no version counter
    versions = [p._version for p in net.parameters()]
    with torch.enable_grad():
        net(r).sum().backward()
    opt.step()
    assert [p._version for p in net.parameters()] == versions  # why the scope, not the versions, decides
    with frozen_weights():
        after_step = net(r)
    assert not torch.equal(after_step, fresh)
    assert torch.equal(after_step, uncached(net, r))

    other = MonotoneMLP1D((8, 8), in_scale=5.0)  # a loaded state dict
    net.load_state_dict(other.state_dict())
    with frozen_weights():
        assert torch.equal(net(r), uncached(other, r))
        net.double()  # another tensor in the parameter's place, even within a scope
        assert torch.equal(net(r.double()), uncached(net, r.double()))


def test_the_cache_stays_out_of_autograd_and_torch_func():
    torch.manual_seed(1)
    net = MonotoneMLP1D((8, 8))
    r = torch.randn(4, requires_grad=True)
    with frozen_weights():
        with torch.no_grad():
            net(r)  # fills the cache
        out = net(r)  # autograd records: derived afresh, the gradient reaches the raw weights
        out.sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.V)
        with torch.no_grad():  # a Jacobian under torch.func (the stability audit's) ignores the cache too
            jac = torch.func.vmap(torch.func.jacrev(lambda x: net(x)))(r.detach())
    assert torch.isfinite(jac).all() and (jac > 0).all()  # 0 < N' <= 1


@torch.no_grad()
def test_the_group_form_caches_per_channel_and_matches_each_solo():
    cfg = compose(["algo=cppo", "net=16"])
    torch.manual_seed(2)
    solos = [constrained_mean(cfg) for _ in range(3)]
    group = StackedConstrainedMean(solos)
    e, s = torch.randn(3 * 5, 2), torch.randn(3 * 5, 2)
    with frozen_weights():
        first = group(e, s)
        assert torch.equal(group(e, s), first)
    assert torch.equal(first, uncached(group, e, s))
    for p in group.parameters():
        p.add_(0.01)  # an update between scopes
    with frozen_weights():
        assert torch.equal(group(e, s), uncached(group, e, s))
        assert not torch.equal(group(e, s), first)


def _tables(folder) -> dict[str, str]:
    return {f: hashlib.sha256((folder / f).read_bytes()).hexdigest()
            for f in (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE)}


def test_a_cppo_group_writes_the_same_tables_with_and_without_the_cache(tmp_path, monkeypatch):
    # 16 envs of 256 steps: 4 batches, each collected in its own scope, the fused Adam steps between them
    cfg = compose([*TINY, "algo=cppo", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
                   "scale.eval_trajectories=8", "algo.num_epochs=2"])
    tables, served = {}, []
    get = cppo_mean.WeightCache.get

    def counting_get(self, params, compute):
        computed = []
        out = get(self, params, lambda: computed.append(1) or compute())
        served.append(not computed)
        return out

    monkeypatch.setattr(cppo_mean.WeightCache, "get", counting_get)
    for cache in (True, False):
        served.clear()
        folders = [tmp_path / str(cache) / f"seed{s}" for s in (0, 1)]
        switched = dataclasses.replace(cfg, speedups=speedups.Speedups(weight_cache=cache))
        run_group([solo(switched, s) for s in (0, 1)], folders)  # the job applies its config's switches
        tables[cache] = [_tables(f) for f in folders]
        if cache:  # most calls (the collector's steps, the rollouts') were served from the cache
            assert sum(served) > 0.9 * len(served), (sum(served), len(served))
        else:
            assert not any(served)
    assert tables[True] == tables[False]
    assert tables[True][0] != tables[True][1]  # the seeds differ: the comparison can fail
