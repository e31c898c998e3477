"""ppo_tc learns: at the quick scale the late training return is clearly better than the early one."""

from __future__ import annotations

import pytest

from peglab.cli import compose
from peglab.train import run_cell


@pytest.mark.slow
def test_ppo_tc_learns_at_the_quick_scale(tmp_path):
    summary = run_cell(compose(["scale=quick", "progress=log"]), tmp_path / "cell")
    first, last = summary["train_return_first_10pct"], summary["train_return_last_10pct"]
    print(f"ppo_tc quick: mean training return first 10% {first:.1f}, last 10% {last:.1f}")
    assert summary["episodes"] == 800
    # Early returns are dominated by the exploration noise (std 1) through the Δu penalty; learning shrinks it
    # and moves the mean toward the goal. Seen here: -9142 -> -5832 (seed 0, 800 episodes).
    assert last > 0.8 * first, (first, last)
