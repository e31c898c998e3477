"""The four recipes of docs/architecture.md, done: a copy of the repository gets exactly the blocks the document
shows (a new algorithm variant, a preset with one claim, a report metric, a new task) and nothing else, then runs
them as a user would, through the command line. What the document says is then what works."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from conftest import TINY

from peglab import names
from peglab.aggregate.paper import REACHED_ONLY

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
RECIPE_FILES = {"peglab/algos/ppo_linear.py", "conf/algo/ppo_linear.yaml", "conf/experiment/width16.yaml",
                "peglab/aggregate/experiments/width16.py", "peglab/aggregate/metrics.py",
                "peglab/envs/lag/__init__.py", "peglab/envs/lag/sim.py", "conf/env/lag.yaml"}
BLOCK = re.compile(r"^```\w+ (file|add-to)=(\S+)\n(.*?)^```$", re.S | re.M)


def recipe_blocks() -> list[tuple[str, str, str]]:
    return BLOCK.findall(DOC.read_text())


def apply(tree: Path, kind: str, target: str, text: str) -> Path:
    """Write a `file=` block, or insert an `add-to=path:SYMBOL` block at the end of SYMBOL's `{...}` literal."""
    if kind == "file":
        path = tree / target
        assert not path.exists(), f"the recipe's {target} already exists"
        path.parent.mkdir(parents=True, exist_ok=True)  # a new task's package
        path.write_text(text)
        return path
    rel, symbol = target.split(":")
    path = tree / rel
    src = path.read_text()
    start = src.index(f"\n{symbol}")
    end = src.index("\n)}\n", start) + 1
    path.write_text(src[:end] + text + src[end:])
    return path


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """A copy of the package and its configs with every recipe block applied."""
    root = tmp_path_factory.mktemp("recipes")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "peglab", root / "peglab", ignore=ignore)
    shutil.copytree(ROOT / "conf", root / "conf", ignore=ignore)
    touched = {apply(root, *b).relative_to(root).as_posix() for b in recipe_blocks()}
    assert touched == RECIPE_FILES
    return root


def run(tree: Path, *args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}  # the copy shadows the installed peglab
    proc = subprocess.run([sys.executable, "-m", *args], cwd=tree, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def changed_files(tree: Path) -> set[str]:
    """Files of the copy that the repository does not hold as they are."""
    out = set()
    for path in tree.rglob("*"):
        if path.is_file() and "__pycache__" not in path.parts and path.suffix in (".py", ".yaml"):
            rel = path.relative_to(tree)
            if not (ROOT / rel).is_file() or (ROOT / rel).read_bytes() != path.read_bytes():
                out.add(rel.as_posix())
    return out


def test_the_recipes_touch_only_their_files(tree):
    assert changed_files(tree) == RECIPE_FILES


def test_recipe_a_new_algorithm_variant_trains_and_reads_as_a_controller(tree, tmp_path):
    """Recipe 1: `algo=ppo_linear` (two files) trains a tiny cell; `peglab knobs` reads its gains, which for a
    linear mean are its weights, entry by entry."""
    run(tree, "peglab", "algo=ppo_linear", *TINY, f"out_dir={tmp_path}", "name=toy")
    (cfg_path,) = [p for p in tmp_path.rglob(names.CONFIG_FILE) if ".hydra" not in p.parts]
    cell = cfg_path.parent
    assert yaml.safe_load(cfg_path.read_text())["algo"]["name"] == "ppo_linear"
    assert (cell / names.DONE_FILE).exists()
    curve = pd.read_csv(cell / names.CURVE_FILE)
    assert (curve.metric == names.TRAIN_RETURN).sum() == 32
    assert len(pd.read_csv(cell / names.EVAL_FILE)) == 2 * 32  # two marks x 32 trajectories
    run(tree, "peglab", "knobs", str(tmp_path / "toy" / "tiny"))
    knobs = pd.read_csv(tmp_path / "toy" / "tiny" / names.KNOBS_FILE)
    last = knobs[knobs.episode == 32].set_index("knob")["value"]
    ckpt = torch.load(sorted((cell / names.CHECKPOINT_DIR).glob("*.pt"))[-1], weights_only=True)
    (W,) = [v for k, v in ckpt["actor"].items() if k.endswith("weight") and tuple(v.shape) == (2, 4)]
    assert last["kp_x"] == pytest.approx(float(W[0, 0]), abs=1e-6)
    assert last["kp_f"] == pytest.approx(float(W[1, 1]), abs=1e-6)
    assert last["ki_x"] == pytest.approx(float(W[0, 2]), abs=1e-6)
    assert last["ki_f"] == pytest.approx(float(W[1, 3]), abs=1e-6)
    cross = max(abs(float(W[i, j])) for i, j in ((0, 1), (1, 0), (0, 3), (1, 2)))
    assert last["cross"] == pytest.approx(cross, abs=1e-6)


@pytest.fixture(scope="module")
def width16_sweep(tree, tmp_path_factory) -> Path:
    """`peglab reproduce --presets width16` at the tiny scale: the new preset, the PI baseline, knobs, report."""
    out = tmp_path_factory.mktemp("width16")
    proc = run(tree, "peglab.cli.reproduce", "--scale", "tiny", "--presets", "width16", "--jobs", "1",
               "--out-dir", str(out), "env.train_horizon=512", "env.test_horizon=1024", "audit.samples=1000")
    assert "reproduce: width16: python -m peglab -m experiment=width16" in proc.stdout
    return out / "paper" / "tiny"


def test_recipe_a_preset_with_one_claim_runs_and_is_reported(width16_sweep):
    """Recipe 2: the preset's two files give `--presets width16`, its cells, its figure and its claim."""
    report = width16_sweep / "report"
    claims = pd.read_csv(report / "claims.csv", keep_default_na=False)
    mine = claims[claims.experiment == "width16"]
    # the claim, and again over the seeds that reached the goal where some did not (peglab.aggregate.outcomes)
    claim = "ppo_tc 3x16: final training return above -2000"
    assert {c.removeprefix(REACHED_ONLY + " ") for c in mine.claim} == {claim} and mine.iloc[0].claim == claim
    assert mine.iloc[0].verdict in ("reproduced", "not reproduced", "inconclusive")
    assert (report / "width16.png").stat().st_size > 0
    text = (report / "report.md").read_text()
    assert "ppo_tc 3x16: final training return above -2000" in text and "- `width16`: 2 of 2 cells done" in text


def test_recipe_a_report_metric_lands_in_results_and_the_report(width16_sweep):
    """Recipe 3: one `Metric` gives a results.csv row per cell, mark and distribution, equal to the quantile
    computed here from eval.csv, and a column of the report's metrics table."""
    results = pd.read_csv(width16_sweep / "results.csv", keep_default_na=False, na_values=[""])
    p90 = results[results.metric == "p90_final_error"]
    trained = p90[p90.algo == "ppo_tc"]
    assert len(trained) == 2 * 2  # two seeds x two marks, train distribution
    for row in trained.itertuples():
        ev = pd.read_csv(Path(row.cell) / names.EVAL_FILE)
        g = ev[(ev[names.EVAL_MARK] == row.mark) & (ev[names.DISTRIBUTION] == row.distribution)]
        assert row.value == pytest.approx(float(g[names.FINAL_ERROR].quantile(0.9)), rel=1e-12)
    text = (width16_sweep / "report" / "report.md").read_text()
    header = next(line for line in text.splitlines() if line.startswith("| arm | distribution | mark | seeds |"))
    assert "p90_final_error" in header


def test_recipe_a_new_task_trains_evaluates_and_audits(tree, tmp_path):
    """Recipe 4: `env=lag` (three files) trains ppo_tc, evaluates on both distributions with its own columns and
    audits it by its closed loop; a certified algorithm is refused on it."""
    run(tree, "peglab", "env=lag", *TINY, "scale.eval_distributions=[train,shifted]", "audit.samples=500",
        f"out_dir={tmp_path}", "name=lag")
    (cfg_path,) = [p for p in tmp_path.rglob(names.CONFIG_FILE) if ".hydra" not in p.parts]
    cell = cfg_path.parent
    assert (cell / names.DONE_FILE).exists() and yaml.safe_load(cfg_path.read_text())["env"]["name"] == "lag"
    ev = pd.read_csv(cell / names.EVAL_FILE)
    assert {"final_e_y", "K", "y_d", "y0", "final_y"} <= set(ev.columns) and "final_e_x" not in ev
    assert set(ev[names.DISTRIBUTION]) == {"train", "shifted"}
    assert ev[names.PRED_KIND].notna().all()  # every test trajectory predicted by the audit
    audit = pd.read_csv(cell / names.AUDIT_FILE)
    assert set(audit.metric) == {"pred_gt_0.2", "pred_gt_0.4", "eq_windup", "eq_missing", "eq_unstable",
                                 "eq_unstable_osc", "eq_unstable_drift"}
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-m", "peglab", "env=lag", "algo=cppo", *TINY, f"out_dir={tmp_path}"],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "derived for the tasks peg, not env=lag" in proc.stderr
