"""The Python API (peglab.compose / run / load_cell, Cell) and `peglab evaluate`: a tiny C-PPO cell trained through
the API, read back, evaluated again (the same rows as its own evaluation), on the shifted distribution, audited."""

from __future__ import annotations

import json
import logging
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import peglab
from peglab import names
from peglab.cells.store import CellFiles
from peglab.cli.evaluate import main as evaluate_main
from peglab.envs.peg import PEG

CELL = ["algo=cppo", "scale=tiny", "scale.episodes=16", "scale.eval_marks=[16]", "scale.checkpoint_marks=[16]",
        "audit.samples=2000", "progress=none"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("api")
    cells = peglab.run([*CELL, f"out_dir={out}"])
    return out, cells


def test_compose_gives_the_validated_config_and_names_a_bad_key():
    cfg = peglab.compose(["algo=cppo", "net=64"])
    assert (cfg.algo.name, cfg.net.actor, cfg.scale.name) == ("cppo", 64, "tiny")
    with pytest.raises(ValueError, match="scale.episodes"):
        peglab.compose(["scale.episodes=8"])  # 16 envs finish 16 episodes at a time
    with pytest.raises(ValueError, match="algo.pi"):
        peglab.compose(["algo.pi.kp=[1]"])


def test_run_trains_the_cell_the_command_line_would(trained):
    out, cells = trained
    (cell,) = cells
    assert cell.path == out / "default" / "tiny" / cell.path.name
    assert cell.path.name.startswith("cppo-net32c32-seed0")
    assert cell.status == names.DONE and cell.marks == [16]
    tables = cell.tables()
    assert set(tables) == {"curve", "eval", "audit"}
    assert len(tables["eval"]) == 64 and set(tables["eval"][names.EVAL_MARK]) == {16}
    assert (tables["curve"].metric == names.TRAIN_RETURN).sum() == 16
    assert "cell done" in (cell.path / "peglab.log").read_text()
    assert cell.summary()["eval_mark"] == 16
    again = peglab.run([*CELL, f"out_dir={out}"])  # done: returned as it is, not retrained
    assert [c.path for c in again] == [cell.path]


def test_evaluate_gives_the_cells_own_rows_and_leaves_its_tables(trained):
    cell = peglab.load_cell(trained[1][0].path)
    before = CellFiles(cell.path).checksums()
    ev = cell.evaluate(mark=16)  # the cell's own protocol again: the same trajectories, the same policy
    assert CellFiles(cell.path).checksums() == before
    assert ev.path == cell.path / names.EVALUATIONS_DIR / "train-ep16-n64"
    assert sorted(p.name for p in ev.path.iterdir()) == sorted([names.EVAL_FILE, names.AUDIT_FILE,
                                                                names.SUMMARY_FILE])
    assert not list((cell.path / names.EVALUATIONS_DIR).glob("*.partial"))
    own = cell.tables()["eval"]
    rows = ev.rows
    assert list(rows.columns) == list(own.columns)
    for col in names.eval_metrics(PEG) + PEG.params:
        np.testing.assert_allclose(rows[col], own[col], rtol=1e-5, atol=1e-7, err_msg=col)
    assert (rows[names.FAILURE_CLASS] == own[names.FAILURE_CLASS]).all()
    own_audit = cell.tables()["audit"]
    for metric, value in ev.audit.items():
        expected = own_audit[own_audit.metric == metric].value.iloc[0]
        assert value == pytest.approx(expected, nan_ok=True), metric
    summary = json.loads((ev.path / names.SUMMARY_FILE).read_text())
    assert summary["checkpoint"].endswith(".pt") and len(summary["checkpoint_sha256"]) == 64
    assert summary["mark"] == 16 and summary["trajectories"] == 64


def test_evaluate_on_the_shifted_distribution(trained):
    cell = peglab.load_cell(trained[1][0].path)
    ev = cell.evaluate(trajectories=32, distribution="shifted", samples=500)
    rows = ev.rows
    assert len(rows) == 32 and set(rows[names.DISTRIBUTION]) == {"shifted"}
    train = cell.tables()["eval"].iloc[:32]
    assert not np.allclose(rows["tau_x"], train["tau_x"])  # other dynamics, drawn from the shifted ranges
    # the metrics are the rows' own: fractions above each threshold, the mean return over the training horizon
    for metric, thr in names.ERROR_THRESHOLDS.items():
        assert ev.metrics[metric] == pytest.approx((rows[names.FINAL_ERROR] > thr).mean())
    assert ev.metrics[names.EVAL_RETURN] == pytest.approx(rows[names.RETURN_TRAIN_HORIZON].mean(), rel=1e-5)
    assert ev.audit["not_certified"] == 0  # C-PPO's policy is certified by construction
    assert [e["distribution"] for e in cell.evaluations()] == ["shifted", "train"]


def test_audit_policy_and_errors(trained):
    cell = peglab.load_cell(trained[1][0].path)
    fr = cell.audit(samples=400, distribution="shifted")
    assert fr["n"] == 400 and fr["not_certified"] == 0 and 0 <= fr["eq_missing"] <= 1
    policy = cell.policy()
    e, sigma = torch.zeros(5, 2), torch.zeros(5, 2)
    u = policy(e, sigma) if cell.config.algo.integral_input else policy(e)
    assert u.shape == (5, 2) and torch.isfinite(u).all()
    with pytest.raises(ValueError, match="no checkpoint at episode 48"):
        cell.policy(mark=48)
    with pytest.raises(ValueError, match="distribution='sideways'"):
        cell.evaluate(distribution="sideways")
    with pytest.raises(ValueError, match="trajectories=0"):
        cell.evaluate(trajectories=0)
    with pytest.raises(ValueError, match="not a cell folder"):
        peglab.load_cell(trained[0])


def test_evaluate_command(trained, capsys):
    cell = trained[1][0].path
    assert evaluate_main([str(cell), "--distribution", "shifted", "--trajectories", "16", "--samples", "300"]) == 0
    out = capsys.readouterr().out
    assert "at episode 16" in out and "shifted distribution, 16 test trajectories" in out
    assert "final error > 0.4:" in out and "not_certified 0.00%" in out
    rows = pd.read_csv(cell / names.EVALUATIONS_DIR / "shifted-ep16-n16" / names.EVAL_FILE)
    assert len(rows) == 16
    assert evaluate_main([str(cell), "--mark", "48"]) == 2
    assert "peglab evaluate: error:" in capsys.readouterr().err


def readme_snippet() -> str:
    """The README's Python API example, exactly as written there (its first ```python block)."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_snippet_runs_as_written(tmp_path):
    code = readme_snippet()
    assert "peglab.load_cell" in code and "evaluate(" in code and "audit(" in code
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cppo 32 32" in proc.stdout  # the compose line: cfg.algo.name, cfg.net.actor, cfg.scale.episodes
    assert "not_certified" in proc.stdout and "frac_final_error_gt_0.2" in proc.stdout
    cells = list((tmp_path / "outputs").rglob(names.DONE_FILE))
    assert len(cells) == 1 and (cells[0].parent / names.EVALUATIONS_DIR / "shifted-ep16-n128").is_dir()
    # its own folder: the README's CLI sweeps (outputs/default/tiny) never gain its cell as another arm
    assert cells[0].parent.parent == tmp_path / "outputs" / "api-example" / "tiny"


def test_policies_keeps_the_weights_only_and_evaluates_as_the_cell(trained, tmp_path, capsys):
    """`peglab policies`: each mark's actor alone, in a cell folder `peglab evaluate` reads with the same numbers."""
    from peglab.cli.policies import main as policies_main

    out, (cell,) = trained
    dest = tmp_path / "policies"
    assert policies_main([str(out / "default" / "tiny"), str(dest)]) == 0
    copy = dest / cell.path.name
    ((episodes, ckpt),) = CellFiles(copy).checkpoint_files()
    assert episodes == 16
    state = torch.load(ckpt, weights_only=True)
    assert set(state) == {"version", "counters", "actor", "weights_only"}  # no optimiser, env or generators
    (orig,) = (cell.path / names.CHECKPOINT_DIR).glob(ckpt.name)
    for k, v in torch.load(orig, weights_only=True)["actor"].items():
        assert torch.equal(state["actor"][k], v), k
    assert ckpt.stat().st_size < orig.stat().st_size
    assert (copy / names.CONFIG_FILE).read_text() == (cell.path / names.CONFIG_FILE).read_text()
    assert "1 cells" in capsys.readouterr().out
    ours, theirs = (peglab.load_cell(p).evaluate(mark=16, trajectories=8, samples=300) for p in (copy, cell.path))
    pd.testing.assert_frame_equal(ours.rows, theirs.rows)
    assert ours.audit == pytest.approx(theirs.audit, nan_ok=True)
    assert policies_main([str(out / "default" / "tiny"), str(dest), "--critic"]) == 0
    assert "critic" in torch.load(ckpt, weights_only=True)
    assert policies_main([str(out), str(out / "inside")]) == 2
    assert "must lie outside" in capsys.readouterr().err


def test_a_mark_with_no_checkpoint_is_refused_naming_the_marks(trained):
    """Mark 7 would round up to the checkpoint at 16 (one round of 16 envs): refused, not evaluated in silence."""
    cell = peglab.load_cell(trained[1][0].path)
    with pytest.raises(ValueError, match="no checkpoint at episode 7: its marks are 16 "):
        cell.evaluate(mark=7, trajectories=4)
    with pytest.raises(ValueError, match="no checkpoint at episode 7"):
        cell.policy(mark=7)


def test_audit_json_is_strict(trained, capsys):
    """`peglab audit --json`: a fraction with no draws to count is null, never NaN (strict JSON readers)."""
    from peglab.cli.audit import main as audit_main

    assert audit_main([str(trained[1][0].path), "--json", "--samples", "300", "--distributions", "train"]) == 0

    def refuse(name):
        raise AssertionError(f"{name} in strict JSON")

    out = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert out["train"]["n"] == 300 and out["train"]["not_certified"] == 0


def test_audit_json_writes_a_nan_fraction_as_null(monkeypatch, capsys):
    """A policy whose goal equilibrium is never found (plain ppo) has no draws to say stable or not: NaN -> null."""
    import peglab.jobs.evaluate as jobs_evaluate
    from peglab.cli.audit import main as audit_main

    monkeypatch.setattr(jobs_evaluate, "audit_cell", lambda *a, **k: {"train": {"eq_missing": 1.0,
                                                                                "eq_unstable": float("nan"), "n": 9}})
    assert audit_main(["any-cell", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"train": {"eq_missing": 1.0, "eq_unstable": None, "n": 9}}


def test_audit_text_says_what_each_fraction_means_and_why_one_is_missing(monkeypatch, capsys):
    """Each fraction printed with its one-line meaning; a fraction with nothing to count says why, not `nan%`."""
    import peglab.jobs.evaluate as jobs_evaluate
    from peglab.cli.audit import main as audit_main

    fractions = dict.fromkeys(names.AUDIT_METRICS, 0.25) | {"frozen_unstable_contact": float("nan"), "n": 9}
    monkeypatch.setattr(jobs_evaluate, "audit_cell", lambda *a, **k: {"train": fractions})
    assert audit_main(["any-cell", "--distributions", "train"]) == 0
    out = capsys.readouterr().out
    assert not re.search(r"\bnan\b", out, re.IGNORECASE)
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  ")}
    assert set(lines) == set(names.AUDIT_METRICS)
    assert "25.000%" in lines["eq_missing"] and names.AUDIT_MEANINGS["eq_missing"] in lines["eq_missing"]
    assert "no sampled state was in contact" in lines["frozen_unstable_contact"]
    assert names.AUDIT_DOC in out


def test_an_evaluation_on_disk_is_read_not_redone_unless_forced(trained, caplog):
    """The same checkpoint, distribution, size and audit draws: the rows on disk come back (nothing rewritten);
    other draws or force=True redo it."""
    cell = peglab.load_cell(trained[1][0].path)
    first = cell.evaluate(trajectories=8, samples=300, log=False)
    summary = first.path / names.SUMMARY_FILE
    written = summary.read_text()
    caplog.clear()  # only the second call's lines (the first's are caught too where the logger is at INFO already)
    with caplog.at_level(logging.INFO, logger="peglab"):
        again = cell.evaluate(trajectories=8, samples=300, log=False)
    assert summary.read_text() == written  # its time stamp too: read, not redone
    assert (again.path, again.mark, again.metrics) == (first.path, first.mark, first.metrics)
    assert again.audit == pytest.approx(first.audit, nan_ok=True)
    assert any(m.startswith("evaluation read, not redone") for m in caplog.messages)
    assert not any("auditing episode" in m for m in caplog.messages)
    other = cell.evaluate(trajectories=8, samples=200, log=False)  # other draws: another audit, redone
    assert json.loads(summary.read_text())["audit_samples"] == 200 and other.path == first.path
    forced = cell.evaluate(trajectories=8, samples=200, force=True, log=False)
    assert json.loads(summary.read_text())["time"] != json.loads(written)["time"]
    assert forced.metrics == pytest.approx(first.metrics)  # the same trajectories and policy: the same numbers
    paths = {e["path"] for e in cell.evaluations()}
    assert first.path in paths and all((p / names.EVAL_FILE).exists() for p in paths)


def test_an_evaluation_says_its_cost_first_and_its_progress_while_it_runs(trained, caplog, monkeypatch):
    import peglab.evaluation.rollout as rollout_mod

    monkeypatch.setattr(rollout_mod, "PROGRESS_EVERY_S", 0.0)  # a line every step of this short rollout
    cell = peglab.load_cell(trained[1][0].path)
    with caplog.at_level(logging.INFO, logger="peglab"):
        cell.evaluate(trajectories=5, samples=100, force=True, log=False)
    first = caplog.messages[0]
    assert first.startswith(f"evaluating {cell.path.name} at episode 16: 5 test trajectories x 8000 steps (eager, "
                            "1 thread) and 100 audit draws, expected ~") and "on an idle core" in first
    steps = [m for m in caplog.messages if m.startswith("rollout of 5 trajectories: step ")]
    assert steps and steps[-1].startswith("rollout of 5 trajectories: step 8,000 of 8,000 (100%)")


def test_the_evaluation_cost_model_by_hand():
    from peglab.evaluation import costs

    # eager: 8000 steps x (0.24 ms + 64 x 0.7 us) = 8000 x 0.2848 ms = 2.2784 s; audit 20000 x 25 us = 0.5 s
    assert costs.rollout_seconds(32, 64, 8000, compiled=False) == pytest.approx(2.2784)
    assert costs.evaluation_seconds(32, 64, 8000, 20000, compiled=False) == pytest.approx(2.7784)
    # compiled: 8000 x (0.13 ms + 8000 x 0.7 us / 1.69) + 8 s of compiling
    assert costs.rollout_seconds(32, 8000, 8000, compiled=True) == pytest.approx(8000 * (0.13e-3 + 5.6e-3 / 1.69) + 8)
    assert costs.audit_seconds(512, 20000) == pytest.approx(0.5 * 16.0 / 0.7)  # a 3x512 net: as its rollout
    assert costs.rollout_seconds(48, 1, 1, False) == costs.rollout_seconds(64, 1, 1, False)  # the nearest width


def test_returns_takes_a_cell_apart_on_its_own_test_trajectories(trained, tmp_path):
    """`peglab returns` on the trained cell with its own number of test trajectories: per trajectory the parts sum
    to the return, which is the evaluation's return over the training horizon of the same trajectory; the summary,
    the report and the figure are written."""
    import pandas as pd

    from peglab.cli.returns import main as returns_main
    from peglab.evaluation.protocol import audit_bounds
    from peglab.evaluation.returns import PARTS

    cell = trained[1][0]
    assert returns_main([str(cell.path), str(tmp_path), "--trajectories", "64"]) == 0
    rows = pd.read_csv(tmp_path / "returns.csv")
    assert len(rows) == 64 and set(rows["mark"]) == {16} and set(rows["algo"]) == {"cppo"}
    assert ((rows[list(PARTS)].sum(axis=1) - rows["return"]).abs() <= 3e-4 * rows["return"].abs()).all()
    ev = cell.tables()["eval"].sort_values("traj")
    gap = rows.sort_values("traj")["return"].to_numpy() - ev[names.RETURN_TRAIN_HORIZON].to_numpy()
    assert abs(gap).max() <= 1e-4 * ev[names.RETURN_TRAIN_HORIZON].abs().max()  # the same draws, compiled or not
    trace = pd.read_csv(tmp_path / "returns_trace.csv")
    assert len(trace) == cell.config.env.train_horizon and trace["traj"].nunique() == 1
    row = rows[rows.traj == trace["traj"].iloc[0]].iloc[0]  # the median trajectory, rolled again on its own
    error = -(trace["e_x"] ** 2 + trace["e_f"] ** 2).pow(0.5).sum()
    assert error == pytest.approx(row["error_transient"] + row["error_steady"], rel=1e-4)
    assert row["return"] == sorted(rows["return"])[len(rows) // 2]
    summary = pd.read_csv(tmp_path / "returns_summary.csv")
    assert list(summary["seed"].astype(str)) == ["0", "all"]
    assert (tmp_path / "returns.png").stat().st_size > 10_000 and "| cppo" in (tmp_path / "returns.md").read_text()
    activity = pd.read_csv(tmp_path / "activity.csv")  # C-PPO certifies: where its slopes sit, at its one mark
    assert sorted(activity["states"]) == ["test", "training"] and set(activity["mark"]) == {16}
    bounds = audit_bounds(cell.config)
    for c, name in enumerate(("x", "f")):  # inside its certified bounds by construction
        assert activity[f"slope_{name}"].between(bounds.h_lo[c] * 0.999, bounds.h_hi[c] * 1.001).all()
    assert "Where the certified slopes sit" in (tmp_path / "returns.md").read_text()
    assert returns_main([str(cell.path), str(tmp_path), "--mark", "7"]) == 2  # no checkpoint there: named
    sweep = tmp_path / "sweep"  # a generalization cell (no policy of its own) beside it is left out
    shutil.copytree(cell.path, sweep / cell.path.name)
    gen = sweep / "generalization" / cell.path.name
    shutil.copytree(cell.path, gen, ignore=shutil.ignore_patterns(names.CHECKPOINT_DIR))
    config = gen / names.CONFIG_FILE
    config.write_text(config.read_text().replace("job: cell", "job: generalize"))
    assert returns_main([str(sweep), str(tmp_path / "both"), "--trajectories", "8"]) == 0
    assert set(pd.read_csv(tmp_path / "both" / "returns.csv")["cell"]) == {cell.path.name}
