"""Each speed-up's switch (peglab.runtime.speedups): off, its plain path runs (checked where the switch acts), and a
replicate group trains the same cell, bit for bit where the switch is `exact`, to float rounding otherwise."""

from __future__ import annotations

import csv
import dataclasses
import math
import sys
from pathlib import Path

import pytest
import torch
from conftest import TINY
from tensordict import TensorDict
from torchrl.modules import ProbabilisticActor

import peglab
from peglab import names
from peglab.algos.cppo_mean import StackedConstrainedMean, WeightCache
from peglab.cells.store import CellFiles
from peglab.cli import compose
from peglab.config import solo
from peglab.envs.env import TaskEnv
from peglab.jobs import run_group
from peglab.jobs.train import start_group
from peglab.learning import activations, replicas
from peglab.learning.frozen import frozen_weights
from peglab.learning.policy import (
    CollectionPolicy,
    PlainExploration,
    build_group,
    collection_policy,
    gaussian_head,
    policy_in_keys,
)
from peglab.learning.ppo import PPOUpdate
from peglab.runtime import speedups

SMALL = [*TINY, "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
         "scale.eval_trajectories=8", "algo.num_epochs=2", "audit.samples=200"]


def test_the_switches_are_the_config_section_and_a_typo_is_refused():
    cfg = compose(["speedups.fused_adam=false"])
    assert speedups.off(cfg.speedups) == ["fused_adam"]
    assert speedups.off(compose([]).speedups) == []  # all on by default (speedups=fast)
    assert speedups.off(compose(["speedups=plain"]).speedups) == list(speedups.NAMES)  # every plain path
    assert speedups.off(compose(["speedups=plain", "speedups.fused_adam=true"]).speedups) == list(speedups.NAMES[1:])
    import yaml

    from peglab.locations import CONF_DIR
    fast = yaml.safe_load((CONF_DIR / "speedups" / "fast.yaml").read_text())
    assert list(fast) == list(speedups.NAMES) and all(v is True for v in fast.values())  # each switch, commented
    with pytest.raises(ValueError, match="speedups.fused_adm.*the switches are"):
        speedups.only_off("fused_adm")
    with speedups.applied({"sigmoid_tanh": False}):
        assert not speedups.on("sigmoid_tanh") and speedups.on("fused_adam")
        with speedups.applied(speedups.all_off()):
            assert not any(speedups.on(n) for n in speedups.NAMES)
        assert speedups.on("fused_adam")
    assert speedups.on("sigmoid_tanh")


def _collected(cfgs, tmp_path):
    """A group's run (peglab.jobs.train.start_group) and one batch its collector gave."""
    run = start_group(cfgs, [CellFiles(tmp_path / f"s{s}") for s in (0, 1)], torch.device("cpu"), False)
    try:
        return run, next(iter(run.collector))
    finally:
        run.collector.shutdown()


def _site(name: str, tmp_path, monkeypatch) -> object:
    """What the code builds or does where switch `name` acts: True on the fast path, False on the plain one."""
    algo = "algo=cppo" if name == "weight_cache" else "algo=ppo_tc"
    cfg = compose([*SMALL, algo])
    cfgs = [solo(cfg, s) for s in (0, 1)]
    if name == "head_log_prob":  # does the loss go through ProbabilisticActor.get_dist (TorchRL's own path)?
        run, batch = _collected(cfgs, tmp_path)
        with torch.no_grad():
            run.update.gae(batch)
        calls, real = [], ProbabilisticActor.get_dist
        with monkeypatch.context() as m:
            m.setattr(ProbabilisticActor, "get_dist", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
            run.update.loss_module(batch.reshape(2, -1)[:, :64])
        return not calls
    if name in ("fused_adam", "shared_loss_params", "no_explained_variance", "trusted_guards"):
        update = PPOUpdate(cfg, build_group(cfgs, torch.device("cpu")), torch.device("cpu"), compiled=True)
        loss = update.loss_module
        return {"fused_adam": bool(update.optim.defaults["fused"]), "shared_loss_params": not loss.functional,
                "no_explained_variance": not loss.log_explained_variance,
                "trusted_guards": update.forward_backward.enabled}[name]
    if name == "untracked_trajectories":
        return ("collector", "traj_ids") not in _collected(cfgs, tmp_path)[1].keys(True)
    if name == "unchecked_tensordicts":  # does the env's step build its output with TensorDict._new_unsafe?
        env = TaskEnv(cfg.env, seed=0)
        td = env.reset().set("action", torch.zeros(cfg.env.num_envs, 2))
        calls, real = [], TensorDict._new_unsafe
        mine = sys.modules[TaskEnv.__module__].__file__

        def counting(cls, *a, **k):
            calls.append(sys._getframe(1).f_code.co_filename == mine)
            return real(*a, **k)

        with monkeypatch.context() as m:
            m.setattr(TensorDict, "_new_unsafe", classmethod(counting))
            env.step(td)
        return any(calls)
    group = build_group(cfgs, torch.device("cpu"))
    if name == "fused_exploration":
        return isinstance(collection_policy(group.actor, cfg, group.generators), CollectionPolicy)
    if name == "batched_matmuls":  # the critic, the actor's mean and C-PPO's mean: each batched, or each vmap'd
        cppo = build_group([solo(compose([*SMALL, "algo=cppo"]), s) for s in (0, 1)], torch.device("cpu"))
        modules = (group.critic.module, gaussian_head(group.actor).mean, gaussian_head(cppo.actor).mean)
        vmapped = {isinstance(m, replicas.StackedModule) for m in modules}
        assert isinstance(modules[2], StackedConstrainedMean) or vmapped == {True}, type(modules[2])
        return "mixed" if len(vmapped) > 1 else not vmapped.pop()
    if name == "weight_cache":
        with torch.no_grad(), frozen_weights():
            return WeightCache.scope() is not None
    if name == "sigmoid_tanh":
        x = torch.linspace(-4, 4, 1001)
        return not torch.equal(activations.tanh(x), torch.tanh(x))
    raise AssertionError(name)


@pytest.mark.parametrize("name", speedups.NAMES)
def test_each_switch_reaches_its_site_and_off_takes_the_plain_path(name, tmp_path, monkeypatch):
    assert _site(name, tmp_path / "on", monkeypatch) is True
    with speedups.applied(speedups.only_off(name)):
        assert _site(name, tmp_path / "off", monkeypatch) is False


@pytest.mark.parametrize("name", speedups.NAMES)
def test_each_switch_is_read_in_the_module_its_entry_names(name):
    source = (Path(peglab.__file__).parent / speedups.BY_NAME[name].where).read_text()
    assert f'"{name}"' in source or f".{name}" in source


def test_a_run_resumed_with_fused_adam_flipped_steps_with_this_run_s_kernel(tmp_path):
    cfg = compose([*SMALL, "algo=ppo_tc"])
    cfgs = [solo(cfg, s) for s in (0, 1)]
    files = [CellFiles(tmp_path / f"s{s}") for s in (0, 1)]
    run_group(cfgs, [f.root for f in files])  # fused, a checkpoint at 16 episodes
    for fused in (False, True):
        with speedups.applied({"fused_adam": fused}):
            run = start_group(cfgs, files, torch.device("cpu"), False)
            run.collector.shutdown()
        assert run.resumed and run.update.optim.state  # Adam's moments came from the checkpoint
        assert all(bool(g["fused"]) is fused for g in run.update.optim.param_groups)


def test_the_plain_exploration_writes_what_the_fused_policy_writes():
    cfg = compose([*SMALL, "algo=ppo_tc"])
    group = build_group([solo(cfg, s) for s in (0, 1)], torch.device("cpu"))
    obs = TensorDict({k: torch.randn(32, 2) for k in policy_in_keys(cfg)}, batch_size=[32])
    out = {}
    for fused in (True, False):
        state = [g.get_state() for g in group.generators]
        with speedups.applied({"fused_exploration": fused}):
            policy = collection_policy(group.actor, cfg, group.generators)
            assert isinstance(policy, CollectionPolicy if fused else PlainExploration)
            with torch.no_grad():
                out[fused] = policy(obs.clone())
        for g, st in zip(group.generators, state, strict=True):
            g.set_state(st)
    for key in ("loc", "scale", "action", group.actor.log_prob_keys[0]):
        assert torch.equal(out[True].get(key), out[False].get(key)), key


def _curve(folder) -> dict[tuple, float]:
    with open(folder / names.CURVE_FILE) as f:
        return {(r["iteration"], r["episodes"], r["metric"]): float(r["value"]) for r in csv.DictReader(f)}


def _train(tmp_path, algo: str, switches) -> list[tuple[bytes, dict, dict]]:
    cfg = compose([*SMALL, f"algo={algo}"])
    cfg = dataclasses.replace(cfg, speedups=switches)
    folders = [tmp_path / f"seed{s}" for s in (0, 1)]
    run_group([solo(cfg, s) for s in (0, 1)], folders)  # the job applies its config's switches
    out = []
    for f in folders:
        ckpt = CellFiles.load_checkpoint(CellFiles(f).latest_checkpoint())
        out.append(((f / names.CURVE_FILE).read_bytes() + (f / names.EVAL_FILE).read_bytes(), _curve(f),
                    {**ckpt["actor"], **{f"critic.{k}": v for k, v in ckpt["critic"].items()}}))
    return out


_BASE: dict[str, list] = {}


@pytest.mark.parametrize("name", [*(n for n in speedups.NAMES if n != "trusted_guards"),  # it acts compiled
                                  "plain:ppo_tc", "plain:cppo"])  # every switch off at once
def test_each_switch_off_trains_the_same_group(name, tmp_path):
    plain = name.startswith("plain:")
    algo = name.split(":")[1] if plain else "cppo" if name == "weight_cache" else "ppo_tc"
    if algo not in _BASE:
        _BASE[algo] = _train(tmp_path / "on", algo, speedups.Speedups())
    on, off = _BASE[algo], _train(tmp_path / "off", algo, speedups.all_off() if plain else speedups.only_off(name))
    assert on[0][0] != on[1][0]  # the seeds differ: a comparison that can fail
    for (tables_on, curve_on, params_on), (tables_off, curve_off, params_off) in zip(on, off, strict=True):
        if not plain and speedups.BY_NAME[name].exact:
            assert tables_off == tables_on
            assert all(torch.equal(params_on[k], params_off[k]) for k in params_on)
            continue
        assert curve_off.keys() == curve_on.keys()
        for key, v in curve_on.items():
            assert math.isclose(curve_off[key], v, rel_tol=1e-3, abs_tol=1e-4), (key, v, curve_off[key])
        for k, p in params_on.items():
            assert torch.allclose(params_off[k], p, rtol=1e-4, atol=1e-5), k
