"""The widest cells' budget (`scale.wide`, peglab.schema.budget): scale=tiny gives its 3x128 .. 3x512 cells 2 episodes
on 2 envs, one mark, 16 test trajectories and 2000 audit draws; every other cell, and a wide cell whose command line set
one of those keys, runs the scale's values. What ran is what the cell's config.yaml says, and the aggregator pools
wide and narrow cells of one scale."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
import yaml

from peglab import names
from peglab.aggregate.data import _shared_scale
from peglab.cli import compose
from peglab.schema import budget

ROOT = Path(__file__).resolve().parents[1]


def test_tiny_gives_its_wide_cells_their_budget_and_the_others_none():
    wide = compose(["net=512c32", "algo=cppo"])
    assert (wide.scale.episodes, wide.scale.checkpoint_marks, wide.scale.eval_marks) == (2, [2], [2])
    assert (wide.env.num_envs, wide.scale.eval_trajectories, wide.audit.samples) == (2, 16, 2000)
    assert wide.scale.generalization_episode == 2 and wide.scale.wide.min_width == 128
    for net in ("128", "256", "512"):
        assert compose([f"net={net}"]).scale.episodes == 2, net
    narrow = compose(["net=64"])
    assert (narrow.scale.episodes, narrow.scale.eval_marks, narrow.env.num_envs) == (32, [16, 32], 16)
    assert narrow.scale.wide is None  # nothing of the budget in a cell it does not change
    assert compose(["net=512", "scale.wide=null"]).scale.episodes == 32
    for scale in ("quick", "paper"):
        assert compose([f"scale={scale}", "net=512"]).scale.wide is None


@pytest.mark.parametrize("given", ["scale.episodes=64", "env.num_envs=8", "audit.samples=500",
                                   "scale.eval_marks=[16]", "scale.eval_trajectories=32"])
def test_a_key_set_on_the_command_line_wins_over_the_budget(given):
    cfg = compose(["net=512", given])
    assert cfg.scale.wide is None
    key, value = given.split("=")
    section, name = key.split(".")
    assert str(getattr(getattr(cfg, section), name)).replace(" ", "") == value
    assert cfg.scale.episodes == (64 if key == "scale.episodes" else 32)


@pytest.mark.parametrize("override, message", [
    ("scale.wide.episodes=5", "config key 'scale.wide.episodes' = 5 is invalid: 5 is not reached exactly: "
                              "scale.wide.num_envs=2 envs finish 2 episodes at a time"),
    ("scale.wide.marks=[8]", "config key 'scale.wide.marks' = [8] is invalid: every mark must lie in (0, "
                             "scale.wide.episodes=2]"),
    ("scale.wide.marks=[]", "config key 'scale.wide.marks' = [] is invalid: must list at least one mark"),
    ("scale.wide.min_width=0", "config key 'scale.wide.min_width' = 0 is invalid: must be > 0"),
    ("scale.wide.audit_samples=0", "config key 'scale.wide.audit_samples' = 0 is invalid: must be > 0"),
])
def test_a_bad_budget_is_refused_under_its_own_key(override, message):
    for net in ("32", "512"):  # whether or not it applies to this cell
        with pytest.raises(ValueError) as err:
            compose([f"net={net}", override])
        assert str(err.value).startswith(message), str(err.value)


def _cell(net: dict, scale: dict):
    return SimpleNamespace(config={"net": net, "scale": scale})


def test_the_pool_takes_wide_and_narrow_cells_of_one_scale_and_refuses_two_budgets():
    wide_spec = {"min_width": 128, "episodes": 4, "marks": [4], "num_envs": 4, "eval_trajectories": 16,
                 "audit_samples": 2000}
    base = {"name": "tiny", "episodes": 32, "checkpoint_marks": [16, 32], "eval_marks": [16, 32],
            "eval_trajectories": 64, "generalization_episode": 16, "seeds": [0, 1]}
    narrow = _cell({"actor": 32, "critic": 32}, {**base, "wide": None})
    old = _cell({"actor": 32, "critic": 32}, dict(base))  # written before the key existed
    ran = {"episodes": 4, "checkpoint_marks": [4], "eval_marks": [4], "eval_trajectories": 16,
           "generalization_episode": 4, "wide": wide_spec}
    wide = _cell({"actor": 512, "critic": 32}, {**base, **ran})
    assert budget.pool_scale(wide.config)[0] == "wide" and budget.pool_scale(narrow.config)[0] == "full"
    assert _shared_scale([wide, narrow, old]) == (narrow.config["scale"], wide_spec, ())  # the narrow cells' scale
    assert _shared_scale([wide])[0]["episodes"] == 4
    assert _shared_scale([narrow, old]) == (narrow.config["scale"], None, ())
    other_budget = _cell({"actor": 256, "critic": 256}, {**base, **ran, "episodes": 8,
                                                         "wide": {**wide_spec, "episodes": 8}})
    with pytest.raises(ValueError, match=r"cells differ in scale\.wide; the paper's claims need one scale"):
        _shared_scale([wide, narrow, other_budget])
    other_seeds = _cell({"actor": 512, "critic": 512}, {**base, **ran, "seeds": [0, 1, 2]})
    with pytest.raises(ValueError, match=r"cells differ in scale\.seeds;"):
        _shared_scale([wide, narrow, other_seeds])
    # an arms report's pool (mixed): the keys every cell holds alike, and the others named; the wide budget's
    # keys differ from the narrow cells' (each arm reads its own), its spec is Pool.wide, not a differing key
    shared, spec, varies = _shared_scale([wide, narrow, other_seeds], mixed=True)
    assert varies == ("checkpoint_marks", "episodes", "eval_marks", "eval_trajectories", "generalization_episode",
                      "seeds")
    assert shared == {"name": "tiny"} and spec == wide_spec
    assert _shared_scale([wide, narrow, other_budget], mixed=True)[1] is None  # two budgets: no one sentence


def test_a_sweep_over_widths_runs_each_cell_its_budget_and_reports_both(tmp_path):
    """A 3x32 and a 3x128 cell in one tiny sweep (1024-step episodes: 2 episodes on 2 envs are one batch): each
    cell's files say what it ran, and the arms report takes both."""
    args = ["-m", "net=32,128", "algo=ppo_tc", "env.train_horizon=1024", "env.test_horizon=512",
            "audit.distributions=[train]", "progress=log", "name=widths", f"out_dir={tmp_path}"]
    res = subprocess.run([sys.executable, "-m", "peglab", *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    sweep = tmp_path / "widths" / "tiny"
    cells = {n: sweep / f"ppo_tc-net{n}c{n}-seed0-audit.distributions=[train],env.test_horizon=512,"
                        "env.train_horizon=1024" for n in (32, 128)}
    for n, cell in cells.items():
        assert (cell / names.DONE_FILE).exists(), n
    ran = {n: yaml.safe_load((cells[n] / names.CONFIG_FILE).read_text()) for n in cells}
    assert ran[128]["scale"]["episodes"] == 2 and ran[128]["env"]["num_envs"] == 2
    assert ran[128]["audit"]["samples"] == 2000 and ran[128]["scale"]["wide"]["min_width"] == 128
    assert ran[32]["scale"]["episodes"] == 32 and ran[32]["scale"]["wide"] is None
    curve = {n: pd.read_csv(cells[n] / names.CURVE_FILE) for n in cells}
    assert curve[128]["episodes"].max() == 2 and curve[32]["episodes"].max() == 32
    assert curve[128]["frames"].max() == 2 * 1024  # per seed: one round of 2 envs
    ev = {n: pd.read_csv(cells[n] / names.EVAL_FILE) for n in cells}
    assert set(ev[128][names.EVAL_MARK]) == {2} and len(ev[128]) == 16
    assert set(ev[32][names.EVAL_MARK]) == {16, 32} and len(ev[32]) == 2 * 64
    log = (cells[128] / "peglab.log").read_text()
    assert "scale=tiny's budget for nets from 128 units wide (scale.wide): 2 episodes on 2 envs" in log
    assert "scale.wide" not in (cells[32] / "peglab.log").read_text()

    agg = subprocess.run([sys.executable, "-m", "peglab.aggregate", str(sweep)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert agg.returncode == 0, agg.stderr[-3000:]
    arms = pd.read_csv(sweep / "report" / "arms.csv").set_index("arm")
    assert list(arms.index) == ["ppo_tc 3x32", "ppo_tc 3x128"]
    assert arms.loc["ppo_tc 3x32", "mark"] == 32 and arms.loc["ppo_tc 3x128", "mark"] == 2  # each its own last
    md = (sweep / "report" / "arms.md").read_text()
    assert ("Scale `tiny`: 32 training episodes per cell, evaluation at [16, 32] on 64 trajectories. Cells from 128 "
            "units wide (actor or critic) ran the scale's budget for them (`scale.wide`): 2 episodes on 2 envs, "
            "evaluation at [2] on 16 trajectories, 2000 audit draws.") in md
