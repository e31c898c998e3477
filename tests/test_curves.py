"""The training curve as a time series (one point per collector batch) and each arm's fixed colour."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from peglab import names
from peglab.aggregate.curve_rules import per_batch
from peglab.aggregate.data import Pool
from peglab.aggregate.plots import PALETTE_SIZE, arm_colours
from peglab.aggregate.tables import CURVE_BINS, seed_curves
from peglab.schema.presets import Arm

ARM = Arm("ppo_tc", 32, 32)


def batched_rows(seed: int, batches: int, envs: int, value=lambda b, e: -100.0 * (b + 1) - e) -> pd.DataFrame:
    """curve.csv's train_return rows of `batches` collector batches, each finishing `envs` episodes at one frame."""
    rows = [{"algo": ARM.algo, "actor": ARM.actor, "critic": ARM.critic, "variant": "", "seed": seed,
             "iteration": b + 1, "frames": (b + 1) * 1000, "episodes": b * envs + e + 1,
             "metric": names.TRAIN_RETURN, "value": value(b, e)}
            for b in range(batches) for e in range(envs)]
    return pd.DataFrame(rows)


def test_per_batch_reduces_the_episodes_a_batch_finished():
    rows = batched_rows(0, 2, 4)  # batch 0: -100, -101, -102, -103; batch 1: -200 ... -203
    b = per_batch(rows)
    assert b["episode"].tolist() == [4, 8]
    assert b["batch_mean"].tolist() == [-101.5, -201.5]
    assert b["batch_std"].to_numpy() == pytest.approx([np.std([0, 1, 2, 3])] * 2)  # population spread: 1.118


def test_a_short_cell_is_one_point_per_batch_not_per_episode():
    """A tiny cell: 16 envs, 2 batches. The curve has 2 points per seed (the batch means at 16 and 32 episodes),
    not 32 per-episode values whose zigzag is the spread across simultaneous envs."""
    curve = pd.concat([batched_rows(s, 2, 16, lambda b, e, s=s: -10.0 * (b + 1) - (e % 2) * 50 - s)
                       for s in (0, 1)], ignore_index=True)
    c = seed_curves(Pool(scale={"episodes": 32}, curve=curve), ARM)
    assert sorted(c["episode"].unique()) == [16, 32]
    by = c.set_index(["seed", "episode"])["value"]
    assert by[(0, 16)] == -35.0 and by[(0, 32)] == -45.0 and by[(1, 32)] == -46.0


def test_a_long_cell_is_binned_over_its_batches():
    """More batches than CURVE_BINS: the batch means averaged per bin of episodes, drawn at the bin's edge."""
    batches, envs = 4 * CURVE_BINS, 16
    curve = batched_rows(0, batches, envs, lambda b, e: -float(b))  # a batch's every episode returns -b
    c = seed_curves(Pool(scale={"episodes": batches * envs}, curve=curve), ARM)
    assert len(c) == CURVE_BINS
    assert c["episode"].tolist() == pytest.approx(np.linspace(0, batches * envs, CURVE_BINS + 1)[1:].tolist())
    assert c["value"].iloc[0] == pytest.approx(-np.mean([0, 1, 2, 3]))  # bin 1 holds batches 0-3


def test_an_arm_keeps_its_colour_whichever_arms_a_figure_shows():
    labels = [f"ppo_tc 3x32 algo.lr={lr:g}" for lr in (1e-4, 3e-4, 1e-3)] + ["cppo 3x32", "ppo 3x32"]
    alone = {lab: arm_colours([lab])[lab] for lab in labels}
    together = arm_colours(labels)
    assert len(set(together.values())) == len(labels)  # distinct while there are colours to spare
    assert arm_colours(labels[::-1]) == together  # the order arms come in does not matter
    moved = [lab for lab in labels if together[lab] != alone[lab]]
    assert len(moved) <= 1  # only a label whose colour another took moves (none, or one, for these five)
    many = arm_colours(f"arm {i}" for i in range(PALETTE_SIZE))
    assert len(set(many.values())) == PALETTE_SIZE
