"""ppo_tc learns: after 800 episodes the late training return is clearly better than the early one."""

from __future__ import annotations

import pytest

from peglab.cli import compose
from peglab.train import run_cell


@pytest.mark.slow
def test_ppo_tc_learns_in_800_episodes(tmp_path):
    # scale=quick's evaluation, with 800 training episodes (quick's own 128 are too few to see learning clearly)
    budget = ["scale=quick", "scale.episodes=800", "scale.checkpoint_marks=[400,800]", "scale.eval_marks=[800]"]
    summary = run_cell(compose([*budget, "progress=log"]), tmp_path / "cell")
    first, last = summary["train_return_first_10pct"], summary["train_return_last_10pct"]
    print(f"ppo_tc 800 episodes: mean training return first 10% {first:.1f}, last 10% {last:.1f}")
    assert summary["episodes"] == 800
    # Early returns are dominated by the exploration noise (std 1) through the Δu penalty; learning shrinks it
    # and moves the mean toward the goal. Seen here: -9142 -> -5832 (seed 0, 800 episodes).
    assert last > 0.8 * first, (first, last)
