"""Hyperparameter search with Hydra's Optuna sweeper (the `optuna` extra): each trial is a cell that returns its
`objective` (peglab.cells.objective), and the sweep's status table lists the cells the sweeper chose."""

from __future__ import annotations

import math
import subprocess
import sys

import pandas as pd
import pytest
import yaml

from peglab import names
from peglab.cells.objective import allowed, cell_value, check

FAST = ["env.train_horizon=256", "env.test_horizon=512", "scale.episodes=16", "scale.checkpoint_marks=[16]",
        "scale.eval_marks=[16]", "scale.eval_trajectories=16", "audit.samples=500", "progress=none", "threads=1"]


def test_an_optuna_sweep_maximises_the_cells_objective(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    cmd = [sys.executable, "-m", "peglab", "-m", "hydra/sweeper=optuna", "algo.lr=tag(log,interval(1e-5,1e-3))",
           "hydra.sweeper.n_trials=3", "hydra.sweeper.direction=maximize", "hydra.sweeper.sampler.seed=0",
           f"out_dir={tmp_path}", *FAST]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    sweep = tmp_path / "default" / "tiny"
    cells = sorted(p.parent for p in sweep.rglob(names.DONE_FILE))
    assert len(cells) == 3  # one cell per trial, each at its own lr
    values = {}
    for c in cells:
        curve = pd.read_csv(c / names.CURVE_FILE)
        at_mark = curve[curve.metric == f"{names.EVAL_RETURN}/train"]
        values[c] = float(at_mark.sort_values("episodes")["value"].iloc[-1])  # the last mark's, by hand
        assert cell_value(c, "eval_return/train") == pytest.approx(values[c])
        assert f"objective eval_return/train = {values[c]:.6g} (returned to the sweeper)" in proc.stderr
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(max(values.values()), rel=1e-6)
    winner = max(values, key=values.get)
    assert yaml.safe_load((winner / names.CONFIG_FILE).read_text())["algo"]["lr"] == \
        pytest.approx(best["best_params"]["algo.lr"])
    assert "3 cells: 3 done" in proc.stderr  # the status table: the cells the sweeper launched
    status = subprocess.run([sys.executable, "-m", "peglab", "status", str(tmp_path)], capture_output=True,
                            text=True, timeout=300)
    assert status.returncode == 0 and "3 cells: 3 done" in status.stdout, status.stdout + status.stderr


def test_the_objective_key_is_checked_and_read_from_the_cells_tables(tmp_path):
    assert allowed(["train"]) == ["train_return_last_10pct", "eval_return/train", "frac_final_error_gt_0.4/train",
                                  "frac_final_error_gt_0.2/train"]
    check("frac_final_error_gt_0.2/train", ["train"])
    with pytest.raises(ValueError, match=r"config key 'objective' = 'eval_return/shifted' is invalid: allowed "
                                         r"values are train_return_last_10pct, eval_return/train"):
        check("eval_return/shifted", ["train"])
    assert math.isnan(cell_value(tmp_path, "eval_return/train"))  # no DONE: nothing to return
    from peglab.cells.store import CellFiles

    files = CellFiles(tmp_path / "cell")
    files.prepare({"seed": 0})
    files.start("cpu")
    files.curve.append([(1, 100, 16, "eval_return/train", -50.0), (2, 200, 32, "eval_return/train", -20.0),
                        (2, 200, 32, "frac_final_error_gt_0.2/train", 0.25)])
    files.mark_done({"train_return_last_10pct": -30.0})
    assert cell_value(files.root, "eval_return/train") == -20.0  # the last mark's
    assert cell_value(files.root, "frac_final_error_gt_0.2/train") == 0.25
    assert cell_value(files.root, "train_return_last_10pct") == -30.0
