"""What a user sees while a cell runs without a terminal: the progress lines (on a fake clock, ETA worked by hand),
the start line, the evaluation's and the audit's announcements, and the smoke-budget note of the summary."""

from __future__ import annotations

import logging
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from peglab import names
from peglab.cells.store import CellFiles
from peglab.config import solo
from peglab.evaluation.protocol import evaluate_group, format_summary, smoke_note
from peglab.learning.policy import build_group, gaussian_head
from peglab.runtime import progress
from peglab.runtime.progress import Progress, duration, start_line

ROOT = Path(__file__).resolve().parents[1]


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(progress, "time", SimpleNamespace(monotonic=c))
    return c


def lines(caplog) -> list[str]:
    out = [r.getMessage() for r in caplog.records if r.name == "peglab"]
    caplog.clear()
    return out


def test_duration_reads_in_seconds_minutes_and_hours():
    assert [duration(s) for s in (0, 42.4, 59.6, 290, 3599, 7500)] == [
        "0 s", "42 s", "1 min 0 s", "4 min 50 s", "59 min 59 s", "2 h 05 min"]


def test_log_mode_writes_a_line_every_30_s_with_the_eta_worked_by_hand(clock, caplog):
    caplog.set_level(logging.INFO, logger="peglab")
    # 100 episodes of 10,000 frames: 1,000,000 frames per seed; evaluations at 50 and 100
    p = Progress("log", total=100, initial=0, frames_per_episode=10_000, eval_marks=[50, 100])
    clock.t = 2.0
    p.update(0, 20_000, [])  # the first update starts the throughput clock (after the first batch)
    clock.t = 29.9
    p.update(0, 300_000, [])
    assert lines(caplog) == []  # 29.9 s since the start: no line yet
    clock.t = 32.0
    p.update(20, 620_000, [-10.0, -20.0])
    # 600,000 frames in 30 s = 20,000 frames/s; 380,000 frames left = 19 s; neither mark's cost known yet
    assert lines(caplog) == ["episodes 20/100  frames 620,000  20,000 frames/s  return -15.0  ETA 19 s + 2 evaluations"]
    clock.t = 40.0
    with p.evaluating():
        clock.t = 100.0  # the mark at 50 costs 60 s, left out of the throughput
    clock.t = 110.0
    p.update(50, 920_000, [])
    # training time 110 - 2 - 60 = 48 s for 900,000 frames: 18,750 frames/s; 80,000 left: 4.27 s, plus one mark
    # at 60 s: 64.27 s
    assert lines(caplog) == ["episodes 50/100  frames 920,000  18,750 frames/s  return -15.0  ETA 1 min 4 s"]
    clock.t = 115.0
    p.update(60, 960_000, [])
    assert lines(caplog) == []  # 5 s after the last line
    clock.t = 116.0
    with p.evaluating():
        clock.t = 126.0
    clock.t = 130.0
    p.update(100, 1_000_000, [-5.0])  # the end: a line whatever the clock says, no ETA
    # 980,000 frames in 130 - 2 - 70 = 58 s: 16,896.6 frames/s
    assert lines(caplog) == ["episodes 100/100  frames 1,000,000  16,897 frames/s  return -5.0"]
    p.close()


def test_a_group_says_its_throughput_is_per_seed_and_none_mode_is_silent(clock, caplog):
    caplog.set_level(logging.INFO, logger="peglab")
    p = Progress("log", total=10, initial=0, frames_per_episode=100, seeds=3)
    p.update(0, 0, [])
    clock.t = 31.0
    p.update(5, 500, [1.0])
    assert lines(caplog) == ["episodes 5/10  frames 500  16 frames/s (x 3 seeds)  return 1.0  ETA 31 s"]
    quiet = Progress("none", total=10, initial=0, frames_per_episode=100)
    quiet.update(0, 0, [])
    clock.t = 100.0
    quiet.update(10, 1000, [1.0])
    assert lines(caplog) == []


def test_with_a_bar_log_lines_are_written_above_it_and_the_console_is_given_back(clock, capsys):
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        p = Progress("bar", total=10, initial=0, frames_per_episode=100)
        assert handler.stream is not sys.stderr  # while the bar shows
        logging.getLogger("peglab").warning("an announcement")
        p.close()
        assert handler.stream is sys.stderr
    finally:
        root.removeHandler(handler)
    assert "an announcement\n" in capsys.readouterr().err


def test_the_start_line_names_what_will_train(tiny_cfg):
    cfg = tiny_cfg("algo=cppo", "net=512c32")
    assert start_line(cfg, [0, 1], "cpu") == (
        "training cppo 3x512 (critic 3x32) tanh, seeds 0, 1 side by side: 32 episodes of 256 steps on 16 envs "
        "(8,192 frames per seed), device cpu; evaluated at episodes 16, 32")
    assert start_line(cfg, [2], "cuda:0", initial=16, compiled=True).startswith(
        "resuming at episode 16 of cppo 3x512 (critic 3x32) tanh, seed 2: ")


def test_a_group_announces_its_policies_and_each_phase(tiny_cfg, tmp_path, caplog):
    """Three seeds, one failed (files None): the live ones are counted; each phase is announced with its size
    before and its time after, in the order it runs (the audits, then the rollouts)."""
    cfg = tiny_cfg("env.num_envs=4", "scale.eval_trajectories=4", "env.test_horizon=64", "audit.samples=50",
                   "audit.distributions=[train]")
    group = build_group([solo(cfg, s) for s in (0, 1, 2)], torch.device("cpu"))
    means = [gaussian_head(a).mean for a in group.solo_actors]
    files = [CellFiles(tmp_path / f"s{s}") for s in (0, 1, 2)]
    for f in files:
        f.root.mkdir()
    caplog.set_level(logging.INFO, logger="peglab")
    evaluate_group(cfg, gaussian_head(group.actor).mean, means, torch.device("cpu"), 16, [files[0], None, files[2]],
                   batched=False)
    got = lines(caplog)
    assert [g.split(": done in ")[0] for g in got] == [
        "auditing episode 16: 2 policies x 50 draws, train distribution",
        "auditing episode 16, train distribution",
        "evaluating episode 16: 2 policies x 4 test trajectories x 64 steps, train distribution, one policy after "
        "the other",
        "evaluating episode 16, train distribution"]
    assert all(g.endswith(" s") for g in got[1::2])


def summary(**over) -> dict:
    return {"scale": "tiny", "episodes": 32, "train_return_first_10pct": -8000.0, "train_return_last_10pct": -9000.0,
            "eval_mark": 32, "final_error_fractions": {}, "audit": {}, "cell_dir": "/x"} | over


def test_the_summary_of_a_smoke_budget_says_the_policy_is_not_trained_yet():
    note = ("  note: scale=tiny (32 episodes) is a smoke-test budget: the policy is not trained yet (failures near "
            "100% are expected; scale=quick trains it, ~2000 episodes)")
    assert smoke_note(summary()) == note and note in format_summary(summary()).splitlines()
    assert smoke_note(summary(eval_mark=99, scale="quick")).startswith("  note: scale=quick (99 episodes) is")
    assert smoke_note(summary(scale=None)).startswith("  note: this budget (32 episodes) is")
    assert smoke_note(summary(eval_mark=100)) is None  # a budget that trains
    assert smoke_note(summary(eval_mark=2000)) is None
    assert smoke_note(summary(eval_mark=0, episodes=0)) is None  # the PI baseline: untrained by design
    assert smoke_note(summary(eval_mark=None)) is None  # nothing evaluated
    # the note only where the policy's numbers look untrained (C-PPO's certified mean settles from the start)
    settled = {"train": {"n": 64, names.FRAC_ERR_GT_04: 0.0, names.FRAC_ERR_GT_02: 0.0}}
    failing = {"train": {"n": 64, names.FRAC_ERR_GT_04: 0.9, names.FRAC_ERR_GT_02: 0.95}}
    assert smoke_note(summary(final_error_fractions=settled)) is None
    assert "smoke-test budget" not in format_summary(summary(final_error_fractions=settled))
    assert smoke_note(summary(final_error_fractions=failing)) == note


def test_the_summary_says_what_its_audit_fractions_mean():
    audit = {f"{d}/{m}": v for d in ("train", "shifted") for m, v in
             (("eq_missing", 1.0), ("eq_unstable", float("nan")), ("not_certified", 1.0))}
    text = format_summary(summary(audit=audit))
    assert "stability audit (train distribution): eq_missing 100.00%, eq_unstable n/a, not_certified 100.00%" in text
    assert not re.search(r"\bnan\b", text, re.IGNORECASE)
    for m in names.AUDIT_SHOWN:  # once, after both distributions' lines
        assert text.count(f"    {m}: {names.AUDIT_MEANINGS[m]}") == 1
    assert names.AUDIT_DOC in text
    assert "stability audit" not in format_summary(summary())  # no audit, no legend
    assert "eq_missing:" not in format_summary(summary())


def test_a_cell_without_a_terminal_says_what_it_does(tmp_path):
    """The command line with stderr piped: the start line, each phase's size before it and its time after, the
    final progress line and the smoke note, on the console and in the cell's peglab.log alike."""
    args = ["scale=tiny", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
            "env.train_horizon=256", "env.test_horizon=512", "scale.eval_trajectories=16", "audit.samples=500",
            "threads=1", f"out_dir={tmp_path}"]
    res = subprocess.run([sys.executable, "-m", "peglab", *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    expected = [
        "training ppo_tc 3x32 tanh, seed 0: 16 episodes of 256 steps on 16 envs (4,096 frames per seed), device cpu; "
        "evaluated at episodes 16",
        "auditing episode 16: 500 draws, train distribution",
        "auditing episode 16, train distribution: done in ",
        "auditing episode 16: 500 draws, shifted distribution",
        "auditing episode 16, shifted distribution: done in ",
        "evaluating episode 16: 16 test trajectories x 512 steps, train distribution",
        "evaluating episode 16, train distribution: done in ",
        "episodes 16/16  frames 4,096  ",
        "  note: scale=tiny (16 episodes) is a smoke-test budget: the policy is not trained yet",
    ]
    (log_file,) = tmp_path.rglob("peglab.log")  # the one cell's
    log = log_file.read_text()
    for text in (res.stderr, log):
        at = [text.find(e) for e in expected]
        assert -1 not in at, [e for e, i in zip(expected, at, strict=True) if i < 0]
        assert at == sorted(at), "announced out of order"


def test_a_long_cell_name_is_a_short_tag_on_each_line_and_whole_once(caplog):
    from peglab.runtime.logs import TAG_MAX, CellFilter, set_cell, short_tag

    long = "ppo_tc-net32c32-seed0-algo.lr=0.0003-algo.ent_coef=0.01-algo.clip_epsilon=0.2-env.num_envs=8"
    other = long.replace("0.0003", "0.0001")
    assert short_tag("ppo_tc-net32c32-seed0") == "ppo_tc-net32c32-seed0"  # short names stay whole
    assert short_tag(long).startswith("ppo_tc-net32c32-seed0+") and len(short_tag(long)) <= TAG_MAX
    assert short_tag(long) != short_tag(other) and short_tag(long) == short_tag(long)
    assert short_tag("cppo-net512c32-seeds0_1_2-" + "x" * 40).startswith("cppo-net512c32-seeds0_1_2+")
    assert len(short_tag("y" * 100)) <= TAG_MAX
    before = CellFilter.cell
    try:
        with caplog.at_level(logging.INFO, logger="peglab"):
            set_cell(long)
        assert CellFilter.cell == short_tag(long)
        assert caplog.messages == [f"log lines tagged [{short_tag(long)}] are cell {long}"]
    finally:
        CellFilter.cell = before
