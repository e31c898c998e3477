"""benchmarks/others.py and learning.py's long runs: an SB3 run stopped at a saved state and started again in a fresh
object goes on exactly as the run that never stopped; where it saves; the weights it keeps at each mark; the curve
verdicts the benchmark prints."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from benchmarks import learning, others, sb3_ppo
from peglab.cli import compose

SMALL = ["progress=none", "net=16", "env.num_envs=2", "env.train_horizon=64", "algo.frames_per_batch=128",
         "algo.num_epochs=2", "algo.num_minibatches=2", "seed=3"]


def test_resume_points_round_to_the_aligned_episodes():
    # every 250 episodes on 16 envs x 4000 steps with batches of 2048 frames: a group ends with a batch every 64
    # episodes (lcm(64000, 2048) = 256000 frames), so 250 -> 256, 500 -> 512, 750 -> 768, 1000 -> 1024
    cfg = compose(["progress=none"])
    assert sb3_ppo.aligned_episodes(cfg) == 64
    assert learning.resume_points(250, 64, 1100) == [256, 512, 768, 1024]
    assert learning.resume_points(250, 64, 1024) == [256, 512, 768]  # none at or after the last mark
    assert learning.resume_points(250, None, 3000) == [] and learning.resume_points(None, 64, 3000) == []
    assert learning.resume_points(10, 64, 200) == [64, 128, 192]  # rounding never gives 0; repeats collapse


@pytest.mark.skipif(not sb3_ppo.AVAILABLE, reason=sb3_ppo.MISSING)
def test_sb3_run_goes_on_after_a_stop_as_if_it_never_stopped(tmp_path):
    cfg = compose(SMALL)
    assert sb3_ppo.aligned_episodes(cfg) == 2  # 2 envs x 64 steps = one batch of 128 frames
    straight = others.SB3Run(cfg)
    straight.train_to(4)
    straight.save(tmp_path / "s.state", {"marks": {"4": "evaluated"}})
    straight.train_to(10)

    torch.manual_seed(12345)  # whatever the process did in between, the state brings its own random streams
    np.random.seed(12345)
    resumed, out = others.SB3Run.restore(cfg, tmp_path / "s.state")
    assert out == {"marks": {"4": "evaluated"}} and resumed.returns() == straight.returns()[:4]
    resumed.train_to(10)
    assert len(straight.returns()) == 10 and resumed.returns() == straight.returns()
    assert resumed.curve() == straight.curve()
    assert resumed.curve()["iteration"] == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]  # a batch ends each group of 2 episodes
    for a, b in zip(resumed.model.policy.parameters(), straight.model.policy.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.skipif(not sb3_ppo.AVAILABLE, reason=sb3_ppo.MISSING)
def test_sb3_run_without_the_saved_random_state_would_differ(tmp_path):
    """The resume test's control: the same stop, but the global random state not restored, gives other returns,
    so that test can fail."""
    cfg = compose(SMALL)
    straight = others.SB3Run(cfg)
    straight.train_to(4)
    straight.save(tmp_path / "s.state", {})
    straight.train_to(8)
    resumed, _ = others.SB3Run.restore(cfg, tmp_path / "s.state")
    torch.manual_seed(12345)  # after the restore: the action noise draws another stream
    resumed.train_to(8)
    assert resumed.returns()[:4] == straight.returns()[:4] and resumed.returns()[4:] != straight.returns()[4:]


def test_train_to_rounds_up_to_whole_groups():
    cfg = compose(SMALL)
    run = others.ReferenceRun(cfg)
    run.train_to(3)  # 2 envs end their episodes together: 4
    assert len(run.returns()) == 4 and run.curve()["iteration"] == [0, 0, 1, 1]
    assert run.resume_every is None


@pytest.mark.skipif(not sb3_ppo.AVAILABLE, reason=sb3_ppo.MISSING)
def test_other_seed_saves_goes_on_and_leaves_the_json(tmp_path, monkeypatch):
    """other_seed on the small config to 8 episodes, marks 4 and 8, a save every 2 episodes: stopped after its
    first save (the run raises there), rerun, it goes on from the state and writes what the straight run writes."""
    overrides = [o for o in SMALL if not o.startswith("seed=")] + ["scale=tiny", "scale.eval_trajectories=4",
                                                                  "env.test_horizon=50", "scale.failure_window=10"]
    straight = tmp_path / "straight.json"
    learning.other_seed("sb3", 3, overrides, [4, 8], str(straight), resume_every=2)
    assert not (tmp_path / "straight.json.state").exists()  # a finished run keeps the JSON only

    stopped = tmp_path / "stopped.json"
    save = others.SB3Run.save
    calls = []

    def save_then_stop(self, path, out):
        save(self, path, out)
        calls.append(len(self.returns()))
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(others.SB3Run, "save", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        learning.other_seed("sb3", 3, overrides, [4, 8], str(stopped), resume_every=2)
    assert calls == [2, 4] and not stopped.exists() and (tmp_path / "stopped.json.state").exists()
    # read back while it goes on, by the JSON's name or the state's, as the audit and the figure read it
    out, rows, going = others.read_run(stopped)
    assert going and sorted(out["marks"]) == ["4"] and rows["episodes"] == [1, 2, 3, 4]
    assert others.read_run(tmp_path / "stopped.json.state")[0] == out
    from benchmarks import plot_others

    drawn = plot_others.other_run(tmp_path / "stopped.json.state")
    assert drawn["going"] and list(drawn["det"]) == [4] and len(drawn["rows"]) == 4
    monkeypatch.setattr(others.SB3Run, "save", save)
    learning.other_seed("sb3", 3, overrides, [4, 8], str(stopped), resume_every=2)
    out, rows, going = others.read_run(stopped)
    assert not going and sorted(out["marks"]) == ["4", "8"] and len(rows["value"]) == 8
    assert not plot_others.other_run(stopped)["going"]
    with pytest.raises(FileNotFoundError, match="no run there"):
        others.read_run(tmp_path / "never.json")
    a, b = json.loads(straight.read_text()), json.loads(stopped.read_text())
    assert [a["marks"][m].pop("weights") for m in ("4", "8")] == ["straight-ep4.pt", "straight-ep8.pt"]
    assert [b["marks"][m].pop("weights") for m in ("4", "8")] == ["stopped-ep4.pt", "stopped-ep8.pt"]
    assert a == b and sorted(a["marks"]) == ["4", "8"] and len(a["curve"]["value"]) == 8
    # each mark's weights (the policy's only) beside the JSON, the same for both runs; they give the mark's policy
    for m in ("4", "8"):
        w = torch.load(tmp_path / f"stopped-ep{m}.pt", weights_only=True)
        assert not any("optimizer" in k for k in w) and "log_std" in w
        straight_w = torch.load(tmp_path / f"straight-ep{m}.pt", weights_only=True)
        assert all(torch.equal(w[k], straight_w[k]) for k in w)
    run = others.SB3Run(compose([*overrides, "seed=3"]))
    run.model.policy.load_state_dict(torch.load(tmp_path / "stopped-ep8.pt", weights_only=True))
    assert run.action_std() == pytest.approx(a["marks"]["8"]["action_std"], rel=1e-6)
    assert not torch.equal(torch.load(tmp_path / "stopped-ep4.pt")["log_std"], run.model.policy.log_std.detach())


def test_verdicts_judge_each_curve_by_the_report_rule():
    # a curve that learns from -9000 to -1000 by episode 1000, then sits at -3000 from 1100 to 2000: collapsed
    ep = np.arange(1, 2001)
    value = np.where(ep <= 1000, -9000 + 8 * ep, np.where(ep <= 1100, -1000.0, -3000.0))
    rows = pd.DataFrame({"iteration": (ep - 1) // 16, "episodes": ep, "value": value})
    flat = rows.assign(value=np.where(ep <= 1000, -9000 + 8 * ep, -1000.0))
    text = learning.verdicts([("sb3", "ppo_tc", 0, rows), ("peglab", "ppo_tc", 1, flat)])
    # by hand: the best 100-episode mean is the batch ending at 1088 (12 ramp episodes -1088..-1000, 88 at -1000:
    # -1005); the batch ending at 1152 is the first whose mean (48 x -1000, 52 x -3000: -2040) is past 2 x 1005
    assert "- sb3 ppo_tc seed 0: collapsed at 1152 (best -1005 at 1088, final -3000, 1 drop)" in text
    assert "- peglab ppo_tc seed 1: no collapse (best -1000" in text


def test_other_seed_is_tested_on_the_cells_own_trajectories(tmp_path):
    """Another implementation's policy at a mark is tested as a peglab cell's is: on the same test trajectories
    (parameters, goals, initial states, row for row) as the cell's own eval rows at that mark, with every column
    the cell's eval.csv has from the rollout."""
    import peglab
    from peglab import names
    from peglab.envs.registry import task

    overrides = [o for o in SMALL if not o.startswith("seed=")] + ["scale=tiny", "scale.eval_trajectories=4",
                                                                  "env.test_horizon=50", "scale.failure_window=10"]
    path = tmp_path / "sb3.json"
    learning.other_seed("sb3", 3, overrides, [4], str(path))
    (cell,) = peglab.run([*overrides, "seed=3", "algo=ppo_tc", "scale.episodes=4", "scale.eval_marks=[4]",
                          "scale.checkpoint_marks=[4]", "audit.samples=64", f"out_dir={tmp_path / 'cells'}"])
    own = cell.tables()["eval"]
    own = own[own[names.DISTRIBUTION] == "train"].reset_index(drop=True)
    theirs = pd.DataFrame(json.loads(path.read_text())["marks"]["4"]["eval"])
    t = task(cell.config.env.name)
    drawn = [*t.params, *t.goals, *t.inits]
    rollout_columns = set(own.columns) - {names.EVAL_MARK, names.DISTRIBUTION, names.TRAJ, *names.PREDICTION_COLUMNS}
    assert len(own) == len(theirs) == 4 and set(theirs.columns) == rollout_columns and drawn
    for c in drawn:
        np.testing.assert_allclose(theirs[c], own[c], rtol=1e-6, err_msg=c)
    assert not np.allclose(theirs[names.FINAL_ERROR], own[names.FINAL_ERROR])  # two policies, one test set


def test_mean_action_is_each_runs_own_mean():
    """The module the rollout and the audit call is the implementation's own deterministic action: SB3's
    distribution mean, the reference's actor, on (error, error_integral) split as peglab passes them."""
    cfg = compose(SMALL)
    obs = torch.randn(5, 4, generator=torch.Generator().manual_seed(0))
    sb3 = others.SB3Run(cfg)
    mean = sb3.model.policy.get_distribution(obs).distribution.mean
    torch.testing.assert_close(others.MeanAction(sb3)(obs[:, :2], obs[:, 2:]), mean)
    ref = others.ReferenceRun(cfg)
    torch.testing.assert_close(others.MeanAction(ref)(obs[:, :2], obs[:, 2:]), ref.ref.actor(obs))


def test_load_weights_gives_back_the_kept_policy():
    cfg = compose(SMALL)
    for kind in (others.SB3Run, others.ReferenceRun):
        trained, fresh = kind(cfg), kind(compose([*SMALL[:-1], "seed=4"]))
        trained.train_to(4)
        obs = torch.randn(3, 4)
        assert not torch.allclose(others.MeanAction(fresh)(obs), others.MeanAction(trained)(obs))
        fresh.load_weights(trained.weights())
        torch.testing.assert_close(others.MeanAction(fresh)(obs), others.MeanAction(trained)(obs))
        assert fresh.action_std() == pytest.approx(trained.action_std())


def test_audit_others_writes_each_mark_once_beside_the_run(tmp_path):
    """The audit of a finished run's kept policies: audit.csv's rows per mark plus the test set's measured fraction
    (the JSON's own) and its per-trajectory prediction; a rerun audits no mark again."""
    from benchmarks import audit_others

    overrides = [o for o in SMALL if not o.startswith("seed=")] + ["scale=tiny", "scale.eval_trajectories=4",
                                                                  "env.test_horizon=50", "scale.failure_window=10"]
    learning.other_seed("sb3", 3, overrides, [4, 8], str(tmp_path / "sb3-seed3.json"))
    small_audit = [*overrides, "audit.samples=32"]
    out = audit_others.audit_run(tmp_path, "sb3", 3, [8], small_audit)
    rows = pd.read_csv(out)
    assert set(rows["mark"]) == {8} and set(rows["distribution"]) == {"train"}
    got = rows.set_index("metric")["value"]
    final = np.array(json.loads((tmp_path / "sb3-seed3.json").read_text())["marks"]["8"]["eval"]["final_error"])
    assert got["test_gt_0.2"] == pytest.approx((final > 0.2).mean())
    assert rows.set_index("metric").loc["pred_gt_0.2", "n"] == 32
    assert {"pred_gt_0.2", "eq_missing", "eq_unstable", "test_pred_gt_0.2"} <= set(got.index)
    audit_others.audit_run(tmp_path, "sb3", 3, None, small_audit)  # mark 8 is there: only 4 is added
    again = pd.read_csv(out)
    assert sorted(again["mark"].unique()) == [4, 8] and len(again) == 2 * len(rows)
    pd.testing.assert_frame_equal(again[again["mark"] == 8].reset_index(drop=True), rows)


def test_spread_keeps_labels_apart_and_near_their_lines():
    from benchmarks.plot_others import spread

    assert spread([-1000.0, -1010.0, -3000.0], 100.0) == [-1000.0, -1100.0, -3000.0]
    assert spread([5.0, 1.0], 1.0) == [5.0, 1.0]  # already apart: as they are


def test_plot_others_judges_each_run_by_the_report_rule(tmp_path):
    """A run that learns then sits at 3x its best cost is drawn with its onset and judged collapsed; one that stays
    is not; a peglab cell folder (curve.csv, eval.csv) is read as a run."""
    from benchmarks import plot_others

    ep = np.arange(1, 2001)
    learn = -9000 + 8 * np.minimum(ep, 1000)
    fall = np.where(ep <= 1100, learn, -3000.0)
    rows = lambda v: pd.DataFrame({"iteration": (ep - 1) // 16, "episodes": ep, "value": v})  # noqa: E731
    cell = tmp_path / "ppo_tc-net256c256-seed2"
    cell.mkdir()
    rows(learn).assign(metric="train_return").to_csv(cell / "curve.csv", index=False)
    pd.DataFrame({"mark": [1000, 2000], "distribution": "train", "return_train_horizon": [-900.0, -950.0]}).to_csv(
        cell / "eval.csv", index=False)
    runs = [dict(impl="sb3", seed=1, rows=rows(fall), det={1000: -800.0, 2000: -6000.0}, going=False),
            plot_others.cell_run(cell)]
    assert runs[1]["seed"] == 2 and runs[1]["det"] == {1000: -900.0, 2000: -950.0} and runs[1]["going"]
    # a cell with identity overrides is labelled by them (not its budget's), apart from the defaults' cells
    variant = tmp_path / "ppo_tc-net256c256-seed0-algo.value_clip_rule=clipped,scale.episodes=1000"
    shutil.copytree(cell, variant)
    (variant / "provenance.json").write_text(json.dumps(
        {"identity": {"scale.episodes": 1000, "algo.value_clip_rule": "clipped"}}))
    runs.append(plot_others.cell_run(variant))
    assert runs[1]["impl"] == "peglab" and runs[2]["impl"] == "peglab algo.value_clip_rule=clipped"
    verdicts = plot_others.draw(runs, tmp_path / "f.png", "test").set_index("impl")
    assert len(verdicts) == 3 and verdicts.loc["peglab algo.value_clip_rule=clipped", "seed"] == 0
    assert plot_others.short("peglab algo.value_clip_rule=clipped") == "clipped" and plot_others.short("sb3") == "sb3"
    assert (tmp_path / "f.png").stat().st_size > 10_000
    assert verdicts.loc["sb3", "collapsed"] and 1100 <= verdicts.loc["sb3", "onset"] <= 1200
    assert not verdicts.loc["peglab", "collapsed"] and verdicts.loc["peglab", "best"] == pytest.approx(-1000, abs=5)
