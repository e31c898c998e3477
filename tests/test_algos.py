"""C-PPO and the PI baseline through the cell pipeline; the audit CLI; the landscape job and its figure."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd

from peglab import names
from peglab.cli.audit import main as audit_main
from peglab.envs.peg import PEG
from peglab.jobs import run_cell


def audit_table(cell_dir):
    a = pd.read_csv(cell_dir / names.AUDIT_FILE)
    return {(r.mark, r.distribution, r.metric): r.value for r in a.itertuples()}


def test_cppo_tiny_cell_trains_and_stays_certified(tiny_cfg, tmp_path):
    summary = run_cell(tiny_cfg("algo=cppo"), tmp_path / "cell")
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    assert (curve.metric == names.TRAIN_RETURN).sum() == 32
    audit = audit_table(tmp_path / "cell")
    for mark in (16, 32):
        assert audit[(mark, "train", "not_certified")] == 0
        assert audit[(mark, "train", "eq_unstable")] == 0
        assert audit[(mark, "train", "eq_missing")] == 0
    assert summary["audit"]["train/not_certified"] == 0


def test_ppo_tc_audit_reports_no_certificate(tiny_cfg, tmp_path):
    run_cell(tiny_cfg("scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]"),
             tmp_path / "cell")
    audit = audit_table(tmp_path / "cell")
    assert audit[(16, "train", "not_certified")] == 1.0  # an unconstrained MLP has q != lam p everywhere
    assert audit[(16, "shifted", "not_certified")] == 1.0
    assert set(d for _, d, _ in audit) == {"train", "shifted"}


def test_pi_cell_evaluates_without_training(tiny_cfg, tmp_path):
    summary = run_cell(tiny_cfg("algo=pi", "scale.eval_trajectories=256", "env.test_horizon=8000"),
                       tmp_path / "cell")
    evals = pd.read_csv(tmp_path / "cell" / names.EVAL_FILE)
    assert len(evals) == 256 and set(evals[names.EVAL_MARK]) == {0}
    assert (evals.final_error <= 0.2).all()
    assert summary["final_error_fractions"]["train"][names.FRAC_ERR_GT_02] == 0
    assert summary["audit"]["train/eq_unstable"] == 0 and summary["audit"]["train/not_certified"] == 0
    assert not (tmp_path / "cell" / names.CHECKPOINT_DIR).exists()
    assert (tmp_path / "cell" / names.DONE_FILE).exists()


def test_audit_cli_on_a_finished_cell_and_on_a_checkpoint(tiny_cfg, tmp_path, capsys):
    run_cell(tiny_cfg("algo=cppo", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]"),
             tmp_path / "cell")
    assert audit_main([str(tmp_path / "cell"), "--samples", "500", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["train"]["not_certified"] == 0 and out["train"]["n"] == 500 and "shifted" in out
    ckpt = next((tmp_path / "cell" / names.CHECKPOINT_DIR).iterdir())
    assert audit_main([str(ckpt), "--samples", "500", "--distributions", "train"]) == 0
    assert "eq_unstable" in capsys.readouterr().out
    assert audit_main([str(tmp_path)]) == 2
    assert "not a cell folder" in capsys.readouterr().err


def test_landscape_experiment_writes_its_figure_and_csv(tmp_path):
    cmd = [sys.executable, "-m", "peglab", "experiment=landscape", f"out_dir={tmp_path}", "landscape.n_p=4",
           "landscape.n_q=3", "landscape.trajectories=8", "env.test_horizon=1500", "progress=none"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "landscape" / "tiny"
    for f in (names.LANDSCAPE_FILE, names.LANDSCAPE_FIG_PNG, names.LANDSCAPE_FIG_PDF, names.DONE_FILE):
        assert (folder / f).stat().st_size > 0, f
    grid = pd.read_csv(folder / names.LANDSCAPE_FILE)
    assert len(grid) == 12 and grid.mean_return.lt(0).all()
    # at (p, q) = (0, 5) every surface is stable; at the largest gains K_sur > 10 oscillates
    low = grid[(grid.p == 0) & (grid.q == 5)].iloc[0]
    high = grid[(grid.p == grid.p.max()) & (grid.q == grid.q.max())].iloc[0]
    assert low["stable_K31"] and not high["stable_K10"]
    assert high.frac_unsettled > low.frac_unsettled
    # the aggregator alone redraws it from the points
    proc = subprocess.run([sys.executable, "-m", "peglab.aggregate", str(tmp_path)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0 and "landscape.png" in proc.stdout


def test_the_aggregator_never_imports_torch():
    code = "import sys, peglab.aggregate.__main__; assert 'torch' not in sys.modules, 'torch imported'"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120).returncode == 0


def test_failure_window_zero_leaves_the_failure_class_column_empty(tiny_cfg, tmp_path):
    run_cell(tiny_cfg("algo=pi", "scale.failure_window=0"), tmp_path / "off")
    run_cell(tiny_cfg("algo=pi"), tmp_path / "on")
    off = pd.read_csv(tmp_path / "off" / names.EVAL_FILE, keep_default_na=False)
    on = pd.read_csv(tmp_path / "on" / names.EVAL_FILE, keep_default_na=False)
    assert list(off.columns) == list(names.eval_columns(PEG)) and set(off[names.FAILURE_CLASS]) == {""}
    assert set(on[names.FAILURE_CLASS]) <= {"oscillating", "drifting", "stuck"} and len(on) == len(off)
