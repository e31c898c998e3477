"""A training cell end to end: the files it writes, determinism, and exact resume after an interruption."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pandas as pd
import pytest
import torch
import yaml

from peglab import names
from peglab.cells.store import CellFiles
from peglab.cli import cell_dir
from peglab.envs.peg import PEG
from peglab.jobs import run_cell


class Stop(KeyboardInterrupt):
    """Raised by a callback to interrupt a cell (as Ctrl-C would)."""


def comparable(cell_dir):
    """The metrics two runs must agree on exactly (everything but wall-clock)."""
    curve = pd.read_csv(cell_dir / names.CURVE_FILE)
    evals = pd.read_csv(cell_dir / names.EVAL_FILE)
    return curve, evals


def test_tiny_cell_writes_its_files(tiny_cfg, tmp_path):
    cfg = tiny_cfg()
    summary = run_cell(cfg, tmp_path / "cell")
    cell = CellFiles(tmp_path / "cell")
    assert cell.done.exists()
    curve, evals = comparable(cell.root)
    assert tuple(curve.columns) == names.CURVE_COLUMNS
    assert tuple(evals.columns) == names.eval_columns(PEG)
    # every trajectory's prediction and where it ended are written (the untrained policy's: a kind each, finite rho)
    kinds = set(evals[names.PRED_KIND])
    assert kinds <= {"stable", "windup", "cycle", "oscillating", "drifting", "none"}
    assert evals[names.PRED_RHO].notna().all()
    assert evals[names.PRED_ERROR].notna().all() and evals[names.FINAL_X].between(1.0, 3.0).all()
    # 32 episodes of 256 steps = 4 batches of 16 envs x 128 steps
    returns = curve[curve.metric == names.TRAIN_RETURN]
    assert len(returns) == 32 and returns.episodes.tolist() == list(range(1, 33))
    assert curve.iteration.max() == 4 and curve.frames.max() == 4 * 2048
    for metric in (names.LOSS_OBJECTIVE, names.LOSS_CRITIC, names.KL_APPROX, names.GRAD_NORM, names.ACTION_STD):
        assert (curve.metric == metric).sum() == 4, metric
    assert curve.value.map(math.isfinite).all()
    assert (returns.value < 0).all()  # every reward is a cost
    # evaluation at marks 16 and 32, 32 trajectories each, on the training distribution
    assert sorted(evals[names.EVAL_MARK].unique()) == [16, 32] and len(evals) == 64
    assert evals[list(names.eval_metrics(PEG))].map(math.isfinite).all().all()
    assert (evals.final_error >= 0).all() and ((evals.K_sur >= 1) & (evals.K_sur <= 31)).all()
    eval_rows = curve[curve.metric.str.startswith(names.EVAL_RETURN)]
    assert len(eval_rows) == 2
    # checkpoints at the marks, config and provenance
    assert [p.name for p in sorted(cell.checkpoints.iterdir())] == ["ep000016-it0000002.pt", "ep000032-it0000004.pt"]
    assert yaml.safe_load(cell.config.read_text())["algo"]["name"] == "ppo_tc"
    prov = json.loads(cell.provenance.read_text())
    assert prov["status"] == names.DONE and prov["device"] == "cpu" and prov["packages"]["torchrl"] == "0.14.1"
    assert {"git_sha", "git_dirty", "start_time", "end_time"} <= set(prov)
    assert summary["episodes"] == 32 and summary["final_error_fractions"]["train"]["n"] == 32
    assert json.loads(cell.summary.read_text()) == summary


def test_same_seed_same_metrics_different_seed_different(tiny_cfg, tmp_path):
    a = comparable(run_cell(tiny_cfg("seed=1"), tmp_path / "a") and tmp_path / "a")
    b = comparable(run_cell(tiny_cfg("seed=1"), tmp_path / "b") and tmp_path / "b")
    c = comparable(run_cell(tiny_cfg("seed=2"), tmp_path / "c") and tmp_path / "c")
    pd.testing.assert_frame_equal(a[0], b[0])
    pd.testing.assert_frame_equal(a[1], b[1])
    assert not a[0].value.equals(c[0].value)


def test_interrupted_cell_resumes_to_the_same_metrics(tiny_cfg, tmp_path):
    cfg = tiny_cfg("seed=5", "scale.checkpoint_marks=[16]", "env.train_horizon=192")  # a checkpoint mid-episode
    run_cell(cfg, tmp_path / "straight")

    def stop_after_first_checkpoint(event):
        if event.checkpoint is not None:
            raise Stop

    with pytest.raises(Stop):
        run_cell(cfg, tmp_path / "resumed", callback=stop_after_first_checkpoint)
    cell = CellFiles(tmp_path / "resumed")
    assert json.loads(cell.provenance.read_text())["status"] == names.INTERRUPTED
    assert not cell.done.exists()
    stopped_at = torch.load(cell.latest_checkpoint(), weights_only=True)["counters"]
    assert 0 < stopped_at["episodes"] < 32 and stopped_at["frames"] % 192 != 0  # inside an episode
    run_cell(cfg, tmp_path / "resumed")
    assert cell.done.exists()
    straight, resumed = comparable(tmp_path / "straight"), comparable(tmp_path / "resumed")
    pd.testing.assert_frame_equal(straight[0], resumed[0])
    pd.testing.assert_frame_equal(straight[1], resumed[1])
    assert len(json.loads(cell.provenance.read_text())["runs"]) == 2


def test_a_done_cell_is_not_rerun_and_a_changed_config_is_refused(tiny_cfg, tmp_path):
    run_cell(tiny_cfg(), tmp_path / "cell")
    mtime = (tmp_path / "cell" / names.CURVE_FILE).stat().st_mtime_ns
    written = (tmp_path / "cell" / names.CONFIG_FILE).read_text()
    run_cell(tiny_cfg("device=cpu", "threads=2"), tmp_path / "cell")  # runtime keys may differ
    assert (tmp_path / "cell" / names.CURVE_FILE).stat().st_mtime_ns == mtime
    # ... and its config.yaml still says what it ran (the visit's threads=2 not written over it)
    assert (tmp_path / "cell" / names.CONFIG_FILE).read_text() == written
    with pytest.raises(ValueError, match="differs in: algo.lr"):
        run_cell(tiny_cfg("algo.lr=0.001"), tmp_path / "cell")


def test_cli_sweep_writes_one_folder_per_cell(tmp_path):
    from conftest import TINY

    from peglab.runtime.logs import short_tag

    cmd = [sys.executable, "-m", "peglab", "-m", "seed=0,1", "net=16", *TINY, "scale.episodes=16",
           "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]", f"out_dir={tmp_path}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    cells = sorted(p.parent.name for p in tmp_path.rglob(names.DONE_FILE))
    assert cells == sorted(cell_dir([*cmd[5:], f"seed={s}"]).name for s in (0, 1))
    # TINY's overrides: four readable, the rest hashed
    assert cells[0].startswith("ppo_tc-net16c16-seed0-audit.samples=2000,env.test_horizon=512,env.train_horizon=256,"
                               "scale.checkpoint_marks=[16],cfg")
    assert proc.stderr.count("peglab: cell done") == 2
    for cell in cells:  # the cell's log: every line names the cell by its short tag (progress too), once whole
        log = (tmp_path / "default" / "tiny" / cell / "peglab.log").read_text()
        starts = [ln for ln in log.splitlines() if ln.startswith("[")]
        assert starts and all(f"][{short_tag(cell)}][" in ln for ln in starts)
        assert short_tag(cell) != cell and f"log lines tagged [{short_tag(cell)}] are cell {cell}" in starts[0]
        assert any("peglab: cell done" in ln for ln in starts)
    for cell in tmp_path.rglob(names.DONE_FILE):
        cfg = yaml.safe_load((cell.parent / names.CONFIG_FILE).read_text())
        assert cfg["net"]["actor"] == 16 and cfg["scale"]["episodes"] == 16
