"""Reliability: bad input fails clearly and writes nothing that looks like a result; interruptions lose nothing;
concurrent launches never train a cell twice; the aggregator trusts only verified cells."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from conftest import TINY

from peglab import names
from peglab.aggregate.__main__ import main as aggregate_main
from peglab.cells.store import CellFiles
from peglab.cli import compose
from peglab.envs.peg import PEG
from peglab.jobs import run_cell
from peglab.jobs.health import TrainingHealthError
from peglab.runtime import interrupts
from peglab.runtime.interrupts import CellInterrupted

ROOT = Path(__file__).resolve().parents[1]
RESULT_FILES = (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE, names.SUMMARY_FILE, names.DONE_FILE)


def result_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name in RESULT_FILES or p.suffix == ".pt"]


class Stop(KeyboardInterrupt):
    pass


def stop_at_first_checkpoint(event):
    if event.checkpoint is not None:
        raise Stop


def interrupted_cell(cfg, folder: Path) -> CellFiles:
    """A cell stopped right after its first checkpoint: a realistic folder to damage."""
    with pytest.raises(Stop):
        run_cell(cfg, folder, callback=stop_at_first_checkpoint)
    return CellFiles(folder)


# --------------------------------------------------------------------------------- the bad-input catalogue
# (overrides, the message it must print). Each is refused before any work, leaving no result file.
CONFIG_CATALOGUE = [
    (["env.num_envs=0"], "config key 'env.num_envs' = 0 is invalid: must be > 0"),
    (["env.num_envs=7"], "'algo.frames_per_batch' = 2048 is invalid: must be a multiple of env.num_envs=7"),
    (["algo.num_minibatches=3"], "'algo.num_minibatches' = 3 is invalid: must divide algo.frames_per_batch"),
    (["algo.frames_per_batch=0"], "'algo.frames_per_batch' = 0 is invalid: must be > 0"),
    (["env.dt=0"], "'env.dt' = 0.0 is invalid: must be > 0"),
    (["env.dt=-0.002"], "'env.dt' = -0.002 is invalid: must be > 0"),
    (["env.tau_z=0.001"], "'env.tau_z' = 0.001 is invalid: must exceed env.dt=0.002"),
    (["env.K_sur_range=[31,1]"], "'env.K_sur_range' = [31.0, 1.0] is invalid: low 31.0 is above high 1.0"),
    (["env.K_sur_range=[]"], "'env.K_sur_range' = [] is invalid: must be a [low, high] pair"),
    (["env.K_sur_range=[0,31]"], "'env.K_sur_range' = [0.0, 31.0] is invalid: surface stiffness must be > 0"),
    (["env.x_d_range=[2.8,1.2]"], "'env.x_d_range' = [2.8, 1.2] is invalid: low 2.8 is above high 1.2"),
    (["env.f_d_range=[-1,0.5]"], "'env.f_d_range' = [-1.0, 0.5] is invalid: desired forces must be < 0"),
    (["env.test_horizon=3"], "'env.test_horizon' = 3 is invalid: must be >= final_window=5"),
    (["env.train_horizon=-5"], "'env.train_horizon' = -5 is invalid: must be > 0"),
    (["env.shift.tau_rel=1.5"], "'env.shift.tau_rel' = 1.5 is invalid: must lie in [0, 1)"),
    (["env.action_mode=relative"], "'env.action_mode' = 'relative' is invalid: allowed values are absolute, "
                                   "incremental"),
    (["env.du_penalty=cubic"], "'env.du_penalty' = 'cubic' is invalid: allowed values are norm, squared"),
    (["algo.gamma=1.5"], "'algo.gamma' = 1.5 is invalid: must lie in [0, 1]"),
    (["algo.lr=-1"], "'algo.lr' = -1.0 is invalid: must lie in (0, 1]"),
    (["net.actor=0"], "'net.actor' = 0 is invalid: must be > 0"),
    (["net.init=xavier"], "'net.init' = 'xavier' is invalid: allowed values are orthogonal, torch_default"),
    (["scale.episodes=0"], "'scale.episodes' = 0 is invalid: must be > 0"),
    (["scale.episodes=-5"], "'scale.episodes' = -5 is invalid: must be > 0"),  # not "nearest: 0", itself refused
    (["scale.eval_marks=[100000]"], "'scale.eval_marks' = [100000] is invalid: every mark must lie in (0, "),
    (["scale.checkpoint_marks=[32,16]"], "'scale.checkpoint_marks' = [32, 16] is invalid: must be strictly increasing"),
    # 16 envs finish 16 episodes at a time: a budget or mark reached far past it is refused, naming the nearest
    (["scale.episodes=8", "scale.checkpoint_marks=[8]", "scale.eval_marks=[8]"],
     "'scale.episodes' = 8 is invalid: 8 is not reached exactly: env.num_envs=16 envs finish 16 episodes at a time, "
     "so training would run to 16 and label it 8; use a multiple of 16 (nearest: 16)"),
    (["scale.eval_marks=[24]"], "'scale.eval_marks' = [24] is invalid: 24 is not reached exactly: env.num_envs=16 "
                                "envs finish 16 episodes at a time, so training would run to 32 and label it 24; use "
                                "a multiple of 16 (nearest: 16 or 32)"),
    # one batch longer than an episode per env: whole batches' episodes at a time (here 4 per batch of 2 envs)
    (["env.num_envs=2", "env.train_horizon=512", "scale.episodes=2", "scale.checkpoint_marks=[2]",
      "scale.eval_marks=[2]"],
     "'scale.episodes' = 2 is invalid: 2 is not reached exactly: one batch (algo.frames_per_batch=2048 on 2 envs) "
     "is 1024 steps per env, more than an episode (env.train_horizon=512), so training finishes the episodes of "
     "whole batches and would run to 4 and label it 2; use a value reached exactly (nearest: 4)"),
    (["env.num_envs=1", "env.train_horizon=300", "scale.episodes=32", "scale.checkpoint_marks=[32]",
      "scale.eval_marks=[32]"], "would run to 34 and label it 32; use a value reached exactly (nearest: 27 or 34)"),
    (["scale.eval_distributions=[moon]"], "'scale.eval_distributions[0]' = 'moon' is invalid: allowed values are "
                                          "train, shifted"),
    (["algo=cppo", "algo.constraint.theta=[1.2,0.9]"], "'algo.constraint.theta' = [1.2, 0.9] is invalid"),
    (["algo=cppo", "algo.constraint.h_lo=[50,0.01]"], "'algo.constraint.h_lo' = [50.0, 0.01] is invalid: the x "
                                                       "lower bound 50.0 must lie in (0, h_hi = 37.53)"),
    (["algo=cppo", "env.action_mode=incremental"], "'env.action_mode' = 'incremental' is invalid: algo=cppo is "
                                                   "certified for absolute commands only"),
    (["device=tpu"], "'device' = 'tpu' is invalid: allowed values are cpu, cuda or cuda:N"),
    (["device=banana"], "'device' = 'banana' is invalid"),
    (["seed=-1"], "'seed' = -1 is invalid: must lie in [0, 1000000000)"),
    (["eval_seed=3"], "'eval_seed' = 3 is invalid: must be >= 1000000000"),
    (["logger=mlflow"], "'logger' = 'mlflow' is invalid: allowed values are none, csv, tensorboard, wandb"),
    (["threads=-2"], "'threads' = '-2' is invalid: auto, or a thread count >= 0 (0 keeps torch's default)"),
    (["threads=all"], "'threads' = 'all' is invalid: auto, or a thread count >= 0"),
    (["audit.samples=0"], "'audit.samples' = 0 is invalid: must be > 0"),
    (["experiment=landscape", "algo=ppo_tc"], "'algo' = 'ppo_tc' is invalid: job=landscape sweeps the PI"),
    # choice keys are Enums in the schema: refused while the config is composed (`--cfg job` too)
    (["progress=fancy"], "config key 'progress' = 'fancy' is invalid: allowed values are auto, bar, log, none"),
    (["logger=tensorbord"], "config key 'logger' = 'tensorbord' is invalid: allowed values are none, csv, "),
    (["job=train"], "config key 'job' = 'train' is invalid: allowed values are cell, landscape, generalize"),
    (["algo.name=sac"], "config key 'algo.name' = 'sac' is invalid: allowed values are ppo, ppo_tc, cppo, "),
    (["algo=cppo", "algo.constraint.certify_for=moon"], "'algo.constraint.certify_for' = 'moon' is invalid"),
    # every float is finite; keys with a meaningful range have it
    (["env.tau_x=inf"], "config key 'env.tau_x' = inf is invalid: must be a finite number"),
    (["env.K1_range=[nan,0.01]"], "'env.K1_range' = [nan, 0.01] is invalid: every entry must be a finite number"),
    (["algo.lr=nan"], "'algo.lr' = nan is invalid: must be a finite number"),
    (["algo.init_log_std=50"], "'algo.init_log_std' = 50.0 is invalid: must lie in [-10.0, 2.0]"),
    (["algo.clip_epsilon=1.5"], "'algo.clip_epsilon' = 1.5 is invalid: must lie in (0, 1)"),
    (["algo.lr=2"], "'algo.lr' = 2.0 is invalid: must lie in (0, 1]"),
    (["audit.contact_fraction=2"], "'audit.contact_fraction' = 2.0 is invalid: must lie in [0, 1]"),
    (["name=../../x"], "config key 'name' = '../../x' is invalid: must be one folder name"),
    (["name=a/b"], "config key 'name' = 'a/b' is invalid: must be one folder name"),
    (["env.x_d_range=[0.5,2.8]"], "'env.x_d_range' = [0.5, 2.8] is invalid: goals must lie inside the position "
                                  "box env.u_x_clip=[1.0, 3.0]"),
]


@pytest.mark.parametrize("overrides,message", CONFIG_CATALOGUE, ids=[" ".join(o) for o, _ in CONFIG_CATALOGUE])
def test_bad_config_values_are_refused_before_work(overrides, message, tmp_path):
    with pytest.raises(ValueError) as info:
        run_cell(compose([*TINY, *overrides, f"out_dir={tmp_path}"]), tmp_path / "cell")
    assert message in str(info.value)
    assert not result_files(tmp_path)


def test_a_budget_of_whole_batches_is_reached_exactly(tmp_path):
    """One env of 300-step episodes, 2048 steps a batch: batch 4 ends the 27th episode (8100 of its 8192 steps),
    which validation accepts (32 it refuses: the catalogue), and training stops there, labelled as reached."""
    cfg = compose([*TINY, "env.num_envs=1", "env.train_horizon=300", "env.test_horizon=300", "scale.episodes=27",
                   "scale.checkpoint_marks=[27]", "scale.eval_marks=[27]", "scale.eval_trajectories=4"])
    run_cell(cfg, tmp_path / "cell")
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    assert curve["episodes"].max() == 27 and curve["frames"].max() == 4 * 2048
    assert [p.name[:8] for p in (tmp_path / "cell" / names.CHECKPOINT_DIR).glob("*.pt")] == ["ep000027"]


def test_cuda_without_cuda_is_refused(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match="'device' = 'cuda' is invalid: this machine has no CUDA device"):
        run_cell(compose([*TINY, "device=cuda"]), tmp_path / "cell")
    assert not result_files(tmp_path)


@pytest.mark.parametrize("overrides,key", [
    (["env.x0_range=[0.5,3.0]"], "env.x0_range"), (["env.z0_range=[0.05,2.0]"], "env.z0_range"),
    (["env.f_d_range=[-5.0,-0.1]"], "env.f_d_range")])
def test_initial_states_and_goals_outside_the_clip_box_are_warned_about_once(overrides, key):
    from peglab.schema import checks, validation

    checks.WARNED.discard(key)
    with pytest.warns(checks.ConfigWarning, match=f"config key '{key}'"):
        cfg = compose(overrides)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validation.validate(cfg)  # once per process: the second check is silent


@pytest.mark.parametrize("overrides,message", [
    (["--cfg", "job", "logger=tensorbord", "progress=fancy"], "config key 'logger' = 'tensorbord' is invalid: "
                                                              "allowed values are none, csv, tensorboard, wandb"),
    (["name=../../x"], "config key 'name' = '../../x' is invalid: must be one folder name"),
    (["-m", "name=../../x", "seed=0,1"], "config key 'name' = '../../x' is invalid: must be one folder name")])
def test_bad_choices_and_names_are_refused_at_composition(overrides, message, tmp_path):
    res = subprocess.run([sys.executable, "-m", "peglab", *overrides], capture_output=True,
                         text=True, cwd=tmp_path, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 2 and f"peglab: error: {message}" in res.stderr, res.stderr
    assert not list(tmp_path.iterdir())  # no folder made, here or above


def _damage_checkpoint(cell: CellFiles, how: str) -> Path:
    ckpt = cell.latest_checkpoint()
    if how == "truncated":
        ckpt.write_bytes(ckpt.read_bytes()[:1000])
    elif how == "corrupted":
        ckpt.write_bytes(os.urandom(5000))
    else:  # from an incompatible version
        state = torch.load(ckpt, weights_only=True)
        state["version"] = 999
        torch.save(state, ckpt)
    return ckpt


@pytest.mark.parametrize("how,message", [
    ("truncated", "cannot be read"),
    ("corrupted", "cannot be read"),
    ("incompatible", "has version 999, this peglab writes 2"),
])
def test_damaged_checkpoints_are_named_and_nothing_is_written(tiny_cfg, tmp_path, how, message):
    cfg = tiny_cfg()
    cell = interrupted_cell(cfg, tmp_path / "cell")
    ckpt = _damage_checkpoint(cell, how)
    before = {p: p.stat().st_mtime_ns for p in (cell.curve.path, cell.eval.path, cell.audit.path)
              if p.exists()}
    with pytest.raises(ValueError) as info:
        run_cell(cfg, tmp_path / "cell")
    assert str(ckpt) in str(info.value) and message in str(info.value)
    assert not cell.done.exists() and not cell.summary.exists()
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert json.loads(cell.provenance.read_text())["status"] == names.FAILED


@pytest.mark.parametrize("damage,message", [
    (lambda p: p.write_text(p.read_text().replace("\n", "\n1,2\n", 3)), "line 2 is corrupt (2 fields, expected 5)"),
    (lambda p: p.write_text("a,b,c\n1,2,3\n"), "has the columns ['a', 'b', 'c'], expected"),
    (lambda p: p.write_bytes(b"\xff\xfe\x00garbage"), "is corrupt (not text"),
])
def test_damaged_metrics_tables_are_named_on_resume(tiny_cfg, tmp_path, damage, message):
    cfg = tiny_cfg()
    cell = interrupted_cell(cfg, tmp_path / "cell")
    damage(cell.curve.path)
    with pytest.raises(ValueError) as info:
        run_cell(cfg, tmp_path / "cell")
    assert str(cell.curve.path) in str(info.value) and message in str(info.value)
    assert not cell.done.exists()


def test_a_torn_last_row_is_dropped_not_trusted(tiny_cfg, tmp_path):
    """A SIGKILL mid-append leaves a last line without its newline: it is cut, never parsed as a short row."""
    cfg = tiny_cfg("scale.checkpoint_marks=[16]")
    cell = interrupted_cell(cfg, tmp_path / "cell")
    with open(cell.curve.path, "a") as f:
        f.write("1,20")  # looks like iteration 1 if it were trusted
    run_cell(cfg, tmp_path / "cell")
    straight = run_cell(cfg, tmp_path / "straight") and pd.read_csv(tmp_path / "straight" / names.CURVE_FILE)
    pd.testing.assert_frame_equal(pd.read_csv(cell.curve.path), straight)


def test_an_eval_table_written_before_its_added_columns_reads_and_grows_in_place(tmp_path):
    """eval.csv gained columns at its end (the final position, the audit's prediction): a cell written before them
    reads with those fields empty, and a newer peglab resuming it rewrites the header (its rows kept) before it
    appends; a header that is not the table's own, older or not, is still refused."""
    from peglab.cells.store import Table

    old = names.eval_columns(PEG)[:-len(names.added_eval_columns(PEG))]
    path = tmp_path / names.EVAL_FILE
    Table(path, old).append([[str(i) for i in range(len(old))]])
    table = Table(path, names.eval_columns(PEG), added=len(names.added_eval_columns(PEG)))
    (row,) = table.read()
    assert row[names.TRAJ] == "2" and all(row[c] == "" for c in names.added_eval_columns(PEG))
    table.append([[f"n{i}" for i in range(len(names.eval_columns(PEG)))]])
    frame = pd.read_csv(path, keep_default_na=False)
    assert tuple(frame.columns) == names.eval_columns(PEG) and len(frame) == 2
    assert frame[names.PRED_ERROR].tolist() == ["", f"n{len(names.eval_columns(PEG)) - 3}"]
    path.write_text(",".join(old[:-1]) + "\n")  # lacks a column the older header had: not an older header
    with pytest.raises(ValueError, match="has the columns"):
        table.read()


def test_corrupted_config_and_changed_config_are_refused(tiny_cfg, tmp_path):
    cfg = tiny_cfg()
    cell = interrupted_cell(cfg, tmp_path / "cell")
    text = cell.config.read_text()
    cell.config.write_text("algo: [unclosed\n")
    with pytest.raises(ValueError, match=r"config.yaml is not valid YAML"):
        run_cell(cfg, tmp_path / "cell")
    cell.config.write_text(text)
    with pytest.raises(ValueError, match=r"differs in: env.K_sur_range"):
        run_cell(tiny_cfg("env.K_sur_range=[1,20]"), tmp_path / "cell")
    assert not cell.done.exists()


def test_an_unwritable_output_folder_is_refused(tiny_cfg, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=r"output folder .*a-file/cell is not writable"):
        run_cell(tiny_cfg(), blocker / "cell")


@pytest.mark.parametrize("override,line", [
    ("algo.lrr=1", "peglab: error: config key 'algo.lrr' does not exist: did you mean 'algo.lr'?; Could not override "
                   "'algo.lrr'; Key 'lrr' not in 'AlgoConfig'; full_key: algo.lrr"),
    ("algo.constraint.h_loo=1", "peglab: error: config key 'algo.constraint.h_loo' does not exist: did you mean "
     "'algo.constraint.h_lo'?; Could not override 'algo.constraint.h_loo'; Key 'h_loo' not in 'ConstraintConfig'; "
     "full_key: algo.constraint.h_loo"),
    ("zzzz=1", "peglab: error: Could not override 'zzzz'; Key 'zzzz' not in 'RunConfig'; full_key: zzzz"),
    ("algo=foo", "peglab: error: Could not find 'algo/foo'; available options: cppo, cppo_lam, cppo_robust, pi, ppo, "
     "ppo_tc"),
    ("net=33", "peglab: error: Could not find 'net/33'; available options: 16, 32, 64, 128, 256, 512, 512c32"),
    ("env.num_envs=abc", "peglab: error: Error merging override env.num_envs=abc; Value 'abc' of type 'str' could "
                         "not be converted to Integer; full_key: env.num_envs"),
])
def test_cli_composition_errors_are_one_line(tmp_path, override, line):
    algo = ["algo=cppo"] if override.startswith("algo.constraint") else []
    proc = subprocess.run([sys.executable, "-m", "peglab", *algo, override, f"out_dir={tmp_path}"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == line
    assert not any(tmp_path.iterdir())


def test_an_override_under_another_algos_section_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "peglab", "algo=ppo", "algo.pi.kp=[1]", f"out_dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("peglab: error: config key 'algo.pi.kp': algo=ppo has no algo.pi section; it "
                                   "belongs to algo=pi (choose one of those, or drop the override)")
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("where", ["a-file", "a-file/below"])
def test_an_out_dir_that_cannot_be_a_folder_is_one_line(tmp_path, where):
    (tmp_path / "a-file").write_text("")
    proc = subprocess.run([sys.executable, "-m", "peglab", f"out_dir={tmp_path / where}"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"peglab: error: config key 'out_dir' = '{tmp_path / where}' is invalid: "
                                   f"{tmp_path / 'a-file'} is a file, not a folder: choose a folder for the cells")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_an_out_dir_where_no_folder_can_be_made_is_one_line_and_leaves_nothing(tmp_path):
    """Permission bits do not say it (root passes them on /proc): peglab tries, in the nearest existing folder."""
    proc = subprocess.run([sys.executable, "-m", "peglab", "out_dir=/proc/peglab-nope"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("peglab: error: config key 'out_dir' = '/proc/peglab-nope' is invalid: cannot "
                                   "create it: no folder can be made in /proc (No such file or directory)")
    assert not list(Path("/proc").glob(".peglab-probe-*"))
    from peglab.cli.folders import _checked_out_dir

    assert _checked_out_dir(str(tmp_path / "new" / "cells")) == str(tmp_path / "new" / "cells")
    assert list(tmp_path.iterdir()) == []  # the probe folder is gone, nothing made


def test_cli_prints_one_line_and_exits_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "peglab", "env.K_sur_range=[31,1]", f"out_dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == ("peglab: error: config key 'env.K_sur_range' = [31.0, 1.0] is "
                                                    "invalid: low 31.0 is above high 1.0")
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------------- training health
def test_a_nan_in_the_loss_fails_the_cell_saying_where(tiny_cfg, tmp_path, monkeypatch):
    import peglab.learning.ppo as ppo

    real = ppo.make_loss
    calls = {"n": 0}

    def poisoned(cfg, actor, critic):
        loss, gae = real(cfg, actor, critic)
        forward = loss.forward

        def nan_after_two_iterations(td):
            calls["n"] += 1
            out = forward(td)
            if calls["n"] > 2 * cfg.algo.num_epochs * cfg.algo.num_minibatches:  # from iteration 3 on
                out.set("loss_objective", out["loss_objective"] * float("nan"))
            return out

        loss.forward = nan_after_two_iterations
        return loss, gae

    monkeypatch.setattr(ppo, "make_loss", poisoned)
    with pytest.raises(TrainingHealthError, match=r"non-finite loss_objective = nan in the PPO update at iteration 3"):
        run_cell(tiny_cfg(), tmp_path / "cell")
    prov = json.loads((tmp_path / "cell" / names.PROVENANCE_FILE).read_text())
    assert prov["status"] == names.FAILED and "at iteration 3 (episodes 16" in prov["error"]
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    assert curve.iteration.max() == 2 and curve.value.notna().all()  # no NaN curve rows were written


# --------------------------------------------------------------------------------- interruptions
KILL_CELL = [*TINY, "env.num_envs=4", "algo.frames_per_batch=512", "env.train_horizon=128", "scale.episodes=48",
             "scale.checkpoint_marks=[8,16,24,32,40,48]", "scale.eval_marks=[24,48]", "progress=none"]


def _start(tmp_path: Path, extra=()) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "peglab", *KILL_CELL, *extra, f"out_dir={tmp_path}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _cell(tmp_path: Path) -> Path:
    return next(p.parent for p in tmp_path.rglob(names.CONFIG_FILE) if p.parent.name != ".hydra")


def _wait_for_rows(cell_dir_parent: Path, iterations: int, proc: subprocess.Popen, timeout=120) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout and proc.poll() is None:
        curves = list(cell_dir_parent.rglob(names.CURVE_FILE))
        if curves:
            try:
                lines = curves[0].read_text().splitlines()[1:]
                if lines and max(int(line.split(",")[0]) for line in lines if line.count(",") == 4) >= iterations:
                    return
            except (ValueError, OSError):
                pass
        time.sleep(0.05)


@pytest.mark.slow  # a long end-to-end run: `make test-slow` (CI runs both)
def test_sigkill_at_random_points_then_resume_gives_the_uninterrupted_metrics(tmp_path):
    straight = tmp_path / "straight"
    assert subprocess.run([sys.executable, "-m", "peglab", *KILL_CELL, f"out_dir={straight}"],
                          capture_output=True, timeout=300).returncode == 0
    killed = tmp_path / "killed"
    rng = random.Random(1234)
    points = sorted(rng.sample(range(1, 12), 5))  # iterations after which to kill (12 in all)
    for it in points:
        proc = _start(killed)
        _wait_for_rows(killed, it, proc)
        time.sleep(rng.uniform(0, 0.3))  # anywhere inside the next iteration, checkpoint writes included
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    proc = _start(killed)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    a, b = _cell(straight), _cell(killed)
    for table in (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE):
        pd.testing.assert_frame_equal(pd.read_csv(a / table), pd.read_csv(b / table), obj=table)
    assert len(json.loads((b / names.PROVENANCE_FILE).read_text())["runs"]) >= 2


@pytest.mark.slow  # a long end-to-end run: `make test-slow` (CI runs both)
def test_sigkill_a_group_at_random_points_then_resume_gives_each_seed_the_uninterrupted_metrics(tmp_path):
    """A replicate group of three (one process): killed at five random points, resumed each time."""
    group = ["seed=[0,1,2]"]
    straight = tmp_path / "straight"
    assert subprocess.run([sys.executable, "-m", "peglab", *KILL_CELL, *group, f"out_dir={straight}"],
                          capture_output=True, timeout=300).returncode == 0
    killed = tmp_path / "killed"
    rng = random.Random(4321)
    for it in sorted(rng.sample(range(1, 12), 5)):
        proc = _start(killed, group)
        _wait_for_rows(killed, it, proc)
        time.sleep(rng.uniform(0, 0.3))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    proc = _start(killed, group)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    cells = lambda root: sorted(p.parent for p in root.rglob(names.CONFIG_FILE) if p.parent.name != ".hydra")  # noqa: E731
    a, b = cells(straight), cells(killed)
    assert [p.name for p in a] == [p.name for p in b] and len(a) == 3
    for x, y in zip(a, b, strict=True):
        for table in (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE):
            pd.testing.assert_frame_equal(pd.read_csv(x / table), pd.read_csv(y / table), obj=f"{y.name} {table}")
        prov = json.loads((y / names.PROVENANCE_FILE).read_text())
        assert len(prov["runs"]) >= 2 and prov["group"] == [0, 1, 2]


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_sigterm_or_sigint_writes_a_checkpoint_and_marks_the_cell_interrupted(tmp_path, sig):
    proc = _start(tmp_path)
    _wait_for_rows(tmp_path, 3, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err
    cell = CellFiles(_cell(tmp_path))
    prov = json.loads(cell.provenance.read_text())
    assert prov["status"] == names.INTERRUPTED and signal.Signals(sig).name in prov["error"]
    ckpt = cell.latest_checkpoint()
    state = torch.load(ckpt, weights_only=True)
    assert state["counters"]["iteration"] >= 3 and ckpt.name.endswith(f"it{state['counters']['iteration']:07d}.pt")
    assert f"checkpoint {ckpt.name} written: rerun to resume" in err
    proc = _start(tmp_path)
    proc.communicate(timeout=300)
    assert proc.returncode == 0 and cell.done.exists()


def test_interruption_in_process_raises_cell_interrupted(tiny_cfg, tmp_path):
    def sigterm_self(event):
        if event.counters.iteration == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(CellInterrupted) as info:
        run_cell(tiny_cfg(), tmp_path / "cell", callback=sigterm_self)
    assert info.value.signum == signal.SIGTERM
    assert CellFiles(tmp_path / "cell").latest_checkpoint().name == "ep000016-it0000003.pt"
    # a lone process (a notebook) forgets the stop with its cell: the next run starts, and resumes
    assert interrupts.requested() is None
    run_cell(tiny_cfg(), tmp_path / "cell")
    assert CellFiles(tmp_path / "cell").done.exists()


STOPS = """
import os, signal, sys, time
from peglab.runtime import interrupts
from peglab.runtime.interrupts import CellInterrupted, StopRequests
from peglab.jobs import run_group
interrupts.record_stops()  # as a sweep's worker between cells
with StopRequests() as stop:
    os.kill(os.getpid(), signal.SIGTERM)
    os.kill(os.getpid(), signal.SIGTERM)  # the same request again (forwarded by a parent): not a second one
    assert stop.signum == signal.SIGTERM
    time.sleep(interrupts.REPEAT_WINDOW_S + 0.2)
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        sys.exit("a later second signal must stop at once")
    except KeyboardInterrupt as exc:
        assert "second SIGTERM" in str(exc)
assert interrupts.requested() == signal.SIGTERM  # a sweep's process remembers it: no further cell
try:
    run_group([], [])
    sys.exit("a cell started after the stop")
except CellInterrupted as exc:
    assert "not started" in str(exc) and exc.signum == signal.SIGTERM
"""


def test_a_sweeps_process_counts_a_repeated_stop_once_and_starts_no_cell_after_it():
    res = subprocess.run([sys.executable, "-c", STOPS], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]


STOP_INSIDE_A_COMPILED_CALL = """
import os, signal, threading, time, torch
from peglab.runtime import compiling
from peglab.runtime.interrupts import StopRequests

def body(x):
    for _ in range(30):
        x = torch.tanh(x @ x)
        if x[0, 0].item() > 10:  # a graph break each step: Python runs between the graphs
            x = x * 2
    return x.sum()

f = compiling.Trusted(torch.compile(body, dynamic=False), warmup=3, name="update")
x = torch.randn(400, 400) / 20
handled = 0
for trial in range(6):
    with StopRequests() as stop:
        for _ in range(4):
            f(x)
        timer = threading.Timer(0.002 * trial, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        f(x)
        timer.join()
        time.sleep(0.01)
        handled += stop.requested
print(handled, f.retries)
"""


def test_a_stop_signal_inside_a_compiled_call_under_trusted_guards_is_not_lost():
    """SIGTERM while a compiled update runs (a graph break between its graphs, the trusted-guards stance): the
    handler runs and the stop is recorded each time. Before interrupts._unseen_by_dynamo, torch.compile's frame hook
    took the handler for code to compile and raised "Recompilation triggered" in its place: 1 of 10 such signals
    was recorded, the other 9 calls were retried as data-dependent branches and the cell trained on (a cppo
    3x512/3x32 cell of overfitting-workstation, 8 minutes past its SIGTERM)."""
    res = subprocess.run([sys.executable, "-c", STOP_INSIDE_A_COMPILED_CALL], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.split() == ["6", "0"]  # every stop recorded, no call retried


# --------------------------------------------------------------------------------- concurrency
@pytest.mark.slow  # a long end-to-end run: `make test-slow` (CI runs both)
def test_two_concurrent_launches_of_a_sweep_train_each_cell_once(tmp_path):
    cmd = [sys.executable, "-m", "peglab", "-m", "seed=0,1,2,3", *TINY, "scale.episodes=16",
           "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]", f"out_dir={tmp_path}"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    # a launch that ends while the other still runs a cell it skipped says so ("running") and exits 1: not done
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0 or (p.returncode == 1 and " running " in err and "failed" not in err), err[-2000:]
    sweep = next(tmp_path.rglob("sweeps")).parent
    status = subprocess.run([sys.executable, "-m", "peglab", "status", str(sweep)], capture_output=True, text=True,
                            timeout=300)
    assert status.returncode == 0 and "4 cells: 4 done" in status.stdout, status.stdout  # both ended: all done
    cells = sorted(p.parent for p in tmp_path.rglob(names.DONE_FILE))
    assert len(cells) == 4
    for cell in cells:
        runs = json.loads((cell / names.PROVENANCE_FILE).read_text())["runs"]
        assert len(runs) == 1, cell
    assert sum(o[1].count("peglab: cell done") for o in outs) >= 4


def test_a_stale_lock_left_by_a_killed_process_is_taken_over(tiny_cfg, tmp_path):
    cell = tmp_path / "cell"
    cell.mkdir()
    (cell / names.LOCK_FILE).write_text("pid 999999 on elsewhere since long ago\n")  # no live flock holds it
    run_cell(tiny_cfg("scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]"), cell)
    assert (cell / names.DONE_FILE).exists()


def test_a_live_lock_makes_the_second_run_skip(tiny_cfg, tmp_path):
    from peglab.cells.store import CellBusy

    files = CellFiles(tmp_path / "cell")
    with files.lock():
        with pytest.raises(CellBusy, match=r"is being run by another process \(pid \d+"):
            run_cell(tiny_cfg(), tmp_path / "cell")


# --------------------------------------------------------------------------------- integrity
def test_the_aggregator_refuses_a_cell_whose_files_changed(tiny_cfg, tmp_path, capsys):
    for seed in (0, 1):
        run_cell(tiny_cfg(f"seed={seed}", "scale.episodes=16", "scale.checkpoint_marks=[16]",
                          "scale.eval_marks=[16]"), tmp_path / f"s{seed}")
    assert aggregate_main([str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / names.CELLS_FILE)
    assert list(table.status) == ["done", "done"]
    evals = tmp_path / "s1" / names.EVAL_FILE
    evals.write_text(evals.read_text().replace("train", "TRAIN", 1))
    assert aggregate_main([str(tmp_path)]) == 2
    out = capsys.readouterr().out
    assert f"corrupt     {tmp_path / 's1'}: {evals} does not match its recorded checksum" in out
    table = pd.read_csv(tmp_path / names.CELLS_FILE)
    assert table.set_index("cell").loc[str(tmp_path / "s1"), "status"] == "corrupt"
    prov = yaml.safe_load((tmp_path / "s0" / names.PROVENANCE_FILE).read_text())
    assert set(prov["checksums"]) == {names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE}
