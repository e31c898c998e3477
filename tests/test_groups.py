"""Replicate groups (peglab.learning.replicas): seeds trained side by side in one process are independent replicates.

Seed 2 trained alone, in the group [0, 1, 2] and in the group [2, 7] must give the same losses and parameters; a
deliberate coupling (advantages normalised over the group, one gradient clip over all seeds) must break that.
Tolerance: the group's batched matmuls (one `baddbmm` over K seeds) reduce in another order than a group of one,
so the numbers agree to float32 rounding, amplified a little by Adam's division by sqrt(v) on tiny gradients: we
allow 1e-4 of each tensor's scale (measured: ~1e-6 after two iterations); a coupling changes them by 1e-2 or more.
A statistic's scale is that of what it is made of, not its own value: the PPO objective is a mean of ratio x
normalised advantage, terms of unit size, whose mean is ~0 by construction (measured 6e-5: relative to itself, its
float32 noise of 5e-8 read as 7.6e-4), so its scale is at least 1 (`STAT_SCALE`).
"""

from __future__ import annotations

import json

import pandas as pd
import pytest
import torch
from conftest import TINY

from peglab import names
from peglab.algos import ALGOS
from peglab.algos.cppo_mean import StackedConstrainedMean
from peglab.cells.store import CellFiles
from peglab.cli import compose
from peglab.config import solo
from peglab.jobs import run_group
from peglab.jobs.health import TrainingHealthError
from peglab.learning import ppo
from peglab.learning.replicas import StackedMLP, StackedModule, stack

SMALL = [*TINY, "env.num_envs=4", "algo.frames_per_batch=256", "algo.num_minibatches=2", "algo.num_epochs=2"]
STATS = (names.LOSS_OBJECTIVE, names.LOSS_CRITIC, names.KL_APPROX, names.CLIP_FRACTION, names.GRAD_NORM)
RTOL = 1e-4
STAT_SCALE = {names.LOSS_OBJECTIVE: 1.0}  # the least scale of a statistic (module docstring)


class Stop(Exception):
    pass


def two_iterations(tmp_path, seeds, *overrides):
    """Seed 2's parameters and loss statistics after two iterations of the group `seeds`."""
    cfg = compose([*SMALL, *overrides])
    captured = {}

    def stop_after_two(event):
        if event.counters.iteration == 2:
            actor, critic = event.group.sync_solo(seeds.index(2))
            captured.update({f"actor.{k}": v.clone() for k, v in actor.state_dict().items()})
            captured.update({f"critic.{k}": v.clone() for k, v in critic.state_dict().items()})
            raise Stop

    folder = tmp_path / "-".join(map(str, seeds))
    with pytest.raises(Stop):
        run_group([solo(cfg, s) for s in seeds], [folder / f"seed{s}" for s in seeds], callback=stop_after_two)
    curve = pd.read_csv(folder / "seed2" / names.CURVE_FILE)
    return captured, curve[curve.metric.isin(STATS)].reset_index(drop=True)


def max_rel_diff(a, b) -> float:
    """The largest difference of two runs' parameters and statistics, relative to each one's scale."""
    pa, ca = a
    pb, cb = b
    out = 0.0
    for k, v in pa.items():
        if v.is_floating_point():
            out = max(out, float((v - pb[k]).abs().max() / (pb[k].abs().max() + 1e-8)))
    assert list(ca.metric) == list(cb.metric)
    for metric, g in ca.groupby("metric"):
        h = cb[cb.metric == metric]
        scale = max(h.value.abs().max(), STAT_SCALE.get(metric, 0.0)) + 1e-8
        out = max(out, float((g.value.to_numpy() - h.value.to_numpy()).__abs__().max() / scale))
    return out


@pytest.mark.parametrize("extra", [(), ("algo.max_grad_norm=0.05",), ("algo=cppo",), ("algo=cppo_lam",)],
                         ids=["default", "clipping", "cppo", "cppo_lam"])
def test_a_seed_trains_the_same_alone_and_in_any_group(tmp_path, extra):
    alone = two_iterations(tmp_path / "a", [2], *extra)
    assert not alone[1].value.isna().any() and len(alone[1]) == 2 * len(STATS)
    for seeds in ([0, 1, 2], [2, 7]):
        assert max_rel_diff(two_iterations(tmp_path / "g", seeds, *extra), alone) < RTOL, seeds


def test_advantages_normalised_over_the_group_couple_the_seeds(tmp_path, monkeypatch):
    alone = two_iterations(tmp_path / "a", [2])
    real = ppo.make_loss

    def group_normalised(cfg, actor, critic):
        loss, gae = real(cfg, actor, critic)
        loss.normalize_advantage_exclude_dims = ()
        return loss, gae

    monkeypatch.setattr(ppo, "make_loss", group_normalised)
    assert max_rel_diff(two_iterations(tmp_path / "g", [0, 1, 2]), alone) > 100 * RTOL


def test_one_gradient_clip_over_all_seeds_couples_them(tmp_path, monkeypatch):
    alone = two_iterations(tmp_path / "a", [2], "algo.max_grad_norm=0.05")

    def one_clip(params, max_norm):
        norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
        return norm.expand(params[0].shape[0])

    monkeypatch.setattr(ppo, "clip_grad_norm_per_seed", one_clip)
    assert max_rel_diff(two_iterations(tmp_path / "g", [0, 1, 2], "algo.max_grad_norm=0.05"), alone) > 100 * RTOL


SHORT = [*SMALL, "scale.episodes=8", "scale.checkpoint_marks=[4,8]", "scale.eval_marks=[8]",
         "scale.eval_trajectories=8"]


def test_a_seed_that_goes_non_finite_fails_alone_and_the_others_go_on(tmp_path):
    cfg = compose(SHORT)
    seeds = [0, 1, 2]
    clean = tmp_path / "clean"
    run_group([solo(cfg, s) for s in seeds], [clean / f"seed{s}" for s in seeds])

    def poison_seed_1(event):
        if event.counters.iteration == 2:
            with torch.no_grad():
                next(event.group.actor.parameters())[1].fill_(float("nan"))

    poisoned = tmp_path / "poisoned"
    with pytest.raises(TrainingHealthError, match=r"seed1: non-finite actions in the collected batch at iteration 3"):
        run_group([solo(cfg, s) for s in seeds], [poisoned / f"seed{s}" for s in seeds], callback=poison_seed_1)
    prov = json.loads((poisoned / "seed1" / names.PROVENANCE_FILE).read_text())
    assert prov["status"] == names.FAILED and "at iteration 3" in prov["error"] and prov["group"] == seeds
    assert not (poisoned / "seed1" / names.DONE_FILE).exists()
    for s in (0, 2):
        assert (poisoned / f"seed{s}" / names.DONE_FILE).exists()
        for table in (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE):
            pd.testing.assert_frame_equal(pd.read_csv(clean / f"seed{s}" / table),
                                          pd.read_csv(poisoned / f"seed{s}" / table), obj=f"seed{s} {table}")


def test_a_group_trains_only_its_unfinished_seeds_and_records_the_group(tmp_path):
    cfg = compose(SHORT)
    run_group([solo(cfg, 1)], [tmp_path / "seed1"])
    done_at = (tmp_path / "seed1" / names.DONE_FILE).stat().st_mtime_ns
    summaries = run_group([solo(cfg, s) for s in (0, 1, 2)], [tmp_path / f"seed{s}" for s in (0, 1, 2)])
    assert all(s is not None for s in summaries)
    assert (tmp_path / "seed1" / names.DONE_FILE).stat().st_mtime_ns == done_at  # not retrained
    assert json.loads((tmp_path / "seed0" / names.PROVENANCE_FILE).read_text())["group"] == [0, 1, 2]
    ckpt = torch.load(CellFiles(tmp_path / "seed2").latest_checkpoint(), weights_only=True)
    assert ckpt["group"] == [0, 2] and ckpt["counters"]["episodes"] == 8  # trained together: the unfinished two


def test_stacked_modules_compute_each_solo_module():
    torch.manual_seed(0)
    from peglab.algos.cppo_mean import build as constrained_mean
    from peglab.learning.nets import ConcatMLP

    mlps = [ConcatMLP(4, 2, 8, 2, "tanh", "orthogonal", 0.01) for _ in range(3)]
    cppo = compose(["algo=cppo"])
    means = [constrained_mean(cppo) for _ in range(3)]
    learned_lam = [constrained_mean(compose(["algo=cppo_lam"])) for _ in range(3)]
    with torch.no_grad():
        for k, m in enumerate(learned_lam):
            m.lam_mix.add_(torch.tensor([-1.0, 2.0]) * k)  # a different integral ratio per seed
    x = torch.randn(3 * 5, 4)
    for solos, kind in ((mlps, StackedMLP), (means, StackedConstrainedMean), (means, StackedModule),
                        (learned_lam, StackedConstrainedMean), (learned_lam, StackedModule)):
        group = stack(solos) if kind is not StackedModule else StackedModule(solos)
        assert type(group) is kind and group.k == 3
        args = (x,) if kind is StackedMLP else (x[:, :2], x[:, 2:])
        out = group(*args)
        for k, m in enumerate(solos):
            rows = slice(5 * k, 5 * (k + 1))
            torch.testing.assert_close(out[rows], m(*(a[rows] for a in args)))
            solo_state = group.solo_state(k)
            assert all(torch.equal(solo_state[n], v) for n, v in m.state_dict().items())


@pytest.mark.parametrize("override,message", [
    ("seed=[0,0]", "config key 'seed' = [0, 0] is invalid: a replicate group's seeds must be distinct"),
    ("seed=[]", "must be an integer seed or a non-empty list of them, e.g. seed=3 or seed=[0,1,2]"),
    ("seed=[0,-2]", "must lie in [0, 1000000000)"),
    ("seeds=[0,1]", "config key 'seeds' does not exist: a replicate group (every seed trained in one process) is "
                    "seed=[0,1,2]"),
])
def test_a_bad_group_is_refused_naming_the_key(override, message):
    with pytest.raises(ValueError) as info:
        compose([override])
    assert message in str(info.value)


def test_a_group_runs_from_the_command_line_into_one_folder_per_seed(tmp_path):
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "peglab", *SHORT, "seed=[3,5]", f"out_dir={tmp_path}"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    sweep = tmp_path / "default" / "tiny"
    cells = sorted(p.parent.name for p in sweep.rglob(names.DONE_FILE))
    assert [c.split("-seed")[1][0] for c in cells] == ["3", "5"] and len(cells) == 2
    for c in cells:
        assert (sweep / c / "peglab.log").read_text().count("cell done") == 2  # the group's lines, in each cell
    assert len(list((sweep / "groups").iterdir())) == 1
    status = subprocess.run([sys.executable, "-m", "peglab", "aggregate", str(sweep)], capture_output=True,
                            text=True, timeout=600)
    assert (sweep / "cells.csv").read_text().count("done") == 2, status.stderr


def test_the_paper_estimate_counts_each_job_as_a_group():
    from peglab.cli.reproduce import estimate_cpu_hours, scale_config
    from peglab.schema.costs import GROUP_GAIN, group_gain

    assert group_gain(32, 5) == GROUP_GAIN[32] and group_gain(64, 5) == GROUP_GAIN[32]
    assert group_gain(128, 5) == GROUP_GAIN[256] and group_gain(512, 5) == GROUP_GAIN[512]
    assert group_gain(32, 2) == 2.0 and group_gain(512, 1) == 1.0  # a group of K gains at most K
    paper = scale_config("paper")
    solo = estimate_cpu_hours({**paper, "seeds": [0]})
    grouped = estimate_cpu_hours(paper)
    # stability's two 3x32 jobs: five seeds' training at 1 / GROUP_GAIN[32] of five lone cells' (+ evaluation)
    assert grouped["stability"] < 5 * solo["stability"] / GROUP_GAIN[32] * 1.5


def test_a_scale_runs_its_presets_stability_first():
    from peglab.cli.reproduce import estimate_cpu_hours, presets_of, scale_config

    assert presets_of(scale_config("paper")) == ["stability", "terminal_constraint", "overfitting", "generalization"]
    quick = scale_config("quick")  # the overfitting preset's wide cells do not fit a workstation's quick budget
    assert presets_of(quick) == ["stability", "terminal_constraint", "generalization"]
    assert set(estimate_cpu_hours(quick)) == {"stability", "terminal_constraint", "generalization"}
    assert presets_of({k: v for k, v in quick.items() if k != "presets"}) == presets_of(scale_config("paper"))


def test_a_groups_batched_rollout_writes_what_one_rollout_per_policy_writes(tmp_path):
    """The batched path (GPUs) and the per-policy path (CPUs, peglab.evaluation.protocol.batched_rollouts) are one
    protocol."""
    from peglab.evaluation.protocol import evaluate_group
    from peglab.learning.policy import build_group, gaussian_head

    cfg = compose([*SHORT, "scale.eval_distributions=[train,shifted]", "audit.samples=200",
                   "audit.distributions=[train]"])
    group = build_group([solo(cfg, s) for s in (0, 1)], torch.device("cpu"))
    means = [gaussian_head(a).mean for a in group.solo_actors]
    out = {}
    for batched in (True, False):
        files = [CellFiles(tmp_path / f"{batched}-{s}") for s in (0, 1)]
        for f in files:
            f.root.mkdir()
        metrics = evaluate_group(cfg, gaussian_head(group.actor).mean, means, torch.device("cpu"), 8, files,
                                 batched=batched)
        rows = [list(m.items()) for m in metrics]
        out[batched] = (rows, [pd.read_csv(f.eval.path) for f in files])
    (rows_b, evals_b), (rows_s, evals_s) = out[True], out[False]
    for a, b in zip(evals_b, evals_s, strict=True):
        assert len(a) == 2 * cfg.scale.eval_trajectories
        pd.testing.assert_frame_equal(a, b, rtol=1e-4)
    for a, b in zip(rows_b, rows_s, strict=True):
        assert [r[0] for r in a] == [r[0] for r in b]
        assert all(abs(x[1] - y[1]) <= 1e-4 * (1 + abs(y[1])) for x, y in zip(a, b, strict=True))


def test_reproduce_runs_the_presets_asked_for(tmp_path, monkeypatch):
    """--presets replaces the scale's list; the steps run in the usual order, then PI, knobs and the aggregator."""
    import subprocess as sp

    from peglab.cli import reproduce

    calls = []

    class Step:  # a preset's or PI's step, as reproduce starts it (Popen: a stop is passed on to it)
        def __init__(self, cmd, **kw):
            calls.append(cmd[2:])
            self.pid = 0

        def wait(self):
            return 0

        poll = wait

    monkeypatch.setattr(reproduce.subprocess, "Popen", Step)
    monkeypatch.setattr(reproduce.subprocess, "run", lambda cmd, **kw: calls.append(cmd[2:]) or
                        sp.CompletedProcess(cmd, 0))
    assert reproduce.main(["--scale", "tiny", "--jobs", "1", "--out-dir", str(tmp_path),
                           "--presets", "generalization", "stability"]) == 0
    firsts = [c[2] if c[1] == "-m" else c[1] for c in calls]  # c: ["peglab", ...] or ["peglab.aggregate", dir]
    assert firsts == ["experiment=stability", "experiment=generalization", "algo=pi", "experiment=generalization",
                      "knobs", str(tmp_path / "paper" / "tiny")]
    assert (tmp_path / "paper" / "tiny" / "reproduce_timings.csv").read_text().count("\n") == 5


@pytest.mark.parametrize("name", list(ALGOS))
def test_every_registered_algorithms_group_form_computes_each_seeds_mean(name):
    """Over the registry: each algorithm's mean (built from its YAML) stacks into a group module whose seed-k
    block is seed k's own mean, whatever form it takes (batched matmuls, the mean's own `stacked`, vmap)."""
    cfg = compose([f"algo={name}"])
    torch.manual_seed(0)
    solos = [ALGOS[name].build_mean(cfg) for _ in range(3)]
    for s in solos[1:]:  # distinct seeds' parameters (the PI controller has none)
        for p in s.parameters():
            p.data.add_(torch.randn_like(p) * 0.1)
    group = stack(solos)
    width = 2 if cfg.algo.integral_input else 1
    inputs = [torch.randn(3 * 5, 2) for _ in range(width)]
    out = group(*inputs)
    for k, m in enumerate(solos):
        rows = slice(5 * k, 5 * (k + 1))
        torch.testing.assert_close(out[rows], m(*(x[rows] for x in inputs)))
