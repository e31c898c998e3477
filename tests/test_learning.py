"""ppo_tc learns: after 800 episodes its deterministic policy reaches the goal on the training distribution (the cell
trains compiled: compile=auto compiles from 500 episodes on).

Judged on what the deterministic (mean) policy does on 256 test trajectories, not only on the training return:
a policy that never touches the surface can still improve its training return by shrinking its noise.
"""

from __future__ import annotations

import pandas as pd
import pytest

from peglab import names
from peglab.cli import compose
from peglab.jobs import run_cell

# scale=quick's evaluation (256 test trajectories of 8000 steps), with 800 training episodes
BUDGET = ["scale=quick", "scale.episodes=800", "scale.checkpoint_marks=[400,800]", "scale.eval_marks=[800]",
          "progress=log"]


def check_learning(cell_dir, *overrides: str) -> None:
    """Train ppo_tc 3x32 seed 0 for 800 episodes into `cell_dir` and assert on its deterministic policy."""
    summary = run_cell(compose([*BUDGET, *overrides]), cell_dir)
    first, last = summary["train_return_first_10pct"], summary["train_return_last_10pct"]
    frac = summary["final_error_fractions"]["train"][names.FRAC_ERR_GT_04]
    curve = pd.read_csv(cell_dir / names.CURVE_FILE)
    det_return = float(curve[curve.metric == f"{names.EVAL_RETURN}/train"].value.iloc[-1])
    print(f"ppo_tc 800 episodes {' '.join(overrides)}: training return first 10% {first:.1f}, last 10% {last:.1f}; "
          f"deterministic return {det_return:.1f}; final error > 0.4 on {100 * frac:.1f}% of 256")
    assert summary["episodes"] == 800 and summary["eval_mark"] == 800
    # Measured here (seed 0, baselines init): 0% above 0.4, deterministic return -651.8, training return
    # -9318.6 -> -2695.2 (eager); compiled (compile=auto compiles 800 episodes): 0%, -629.6, -9318.5 -> -2605.5.
    # With net.init=torch_default: 84.0% above 0.4, -4139.9, and every test trajectory ends off the surface
    # (final |e_f| = |f_d|): the policy settles without contact.
    assert frac <= 0.05, f"final error > 0.4 on {100 * frac:.1f}% of the test trajectories (allowed: 5%)"
    assert det_return > -1500, f"deterministic return {det_return:.1f} (required: > -1500)"
    # Early returns are dominated by the exploration noise (std 1) through the Δu penalty.
    assert last > 0.8 * first, (first, last)


@pytest.mark.slow
def test_ppo_tc_learns_in_800_episodes(tmp_path):
    check_learning(tmp_path / "cell")
