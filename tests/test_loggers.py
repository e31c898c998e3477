"""Optional training-curve mirrors through TorchRL's loggers."""

from __future__ import annotations

import importlib.util

import pandas as pd
import pytest

from peglab import names
from peglab.jobs import run_cell


def test_csv_mirror_copies_the_training_curve(tiny_cfg, tmp_path):
    run_cell(tiny_cfg("logger=csv", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]"),
             tmp_path / "cell")
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    scalars = tmp_path / "cell" / "logs" / "csv" / "scalars"
    for metric in (names.TRAIN_RETURN_MEAN, names.TRAIN_RETURN_STD, names.LOSS_OBJECTIVE,
                   f"{names.EVAL_RETURN}/train"):
        mirrored = pd.read_csv(scalars / f"{metric}.csv", header=None, names=["frames", "value"])
        rows = curve[curve.metric == metric]
        assert mirrored.frames.tolist() == rows.frames.tolist(), metric
        assert mirrored.value.to_numpy() == pytest.approx(rows.value.to_numpy()), metric
    # one step per collector batch: the per-episode returns (16 envs finish at one frame) stay in curve.csv only
    assert not (scalars / f"{names.TRAIN_RETURN}.csv").exists()


def test_the_batch_rows_are_the_mean_and_spread_of_the_batch_episodes(tiny_cfg, tmp_path):
    run_cell(tiny_cfg("scale.episodes=32", "scale.checkpoint_marks=[32]", "scale.eval_marks=[32]"), tmp_path / "c")
    curve = pd.read_csv(tmp_path / "c" / names.CURVE_FILE)
    per_episode = curve[curve.metric == names.TRAIN_RETURN]
    assert len(per_episode) == 32 and per_episode.frames.nunique() == 2  # 16 envs: two batches of 16 episodes
    for metric, reduce in ((names.TRAIN_RETURN_MEAN, lambda v: v.mean()),
                           (names.TRAIN_RETURN_STD, lambda v: v.std(ddof=0))):
        rows = curve[curve.metric == metric].set_index("iteration")
        assert rows.frames.is_unique and len(rows) == 2, metric
        expected = per_episode.groupby("iteration")["value"].agg(reduce)
        assert rows["value"].to_numpy() == pytest.approx(expected.loc[rows.index].to_numpy()), metric
        assert rows["episodes"].tolist() == [16, 32], metric  # the episodes reached at the batch's end


@pytest.mark.parametrize("kind", ["tensorboard", "wandb"])
def test_missing_logger_package_is_a_clear_error_before_work(tiny_cfg, kind):
    if importlib.util.find_spec(kind) is not None:
        pytest.skip(f"{kind} is installed here")
    expected = rf"logger' = '{kind}' needs the '{kind}' package.*pip install 'peglab\[{kind}\]'"
    with pytest.raises(ValueError, match=expected):
        tiny_cfg(f"logger={kind}")


def test_tensorboard_mirror_writes_events(tiny_cfg, tmp_path):
    pytest.importorskip("tensorboard")
    run_cell(tiny_cfg("logger=tensorboard", "scale.episodes=16", "scale.checkpoint_marks=[16]",
                      "scale.eval_marks=[16]"), tmp_path / "cell")
    assert list((tmp_path / "cell" / "logs").rglob("events.out.tfevents.*"))


class _Stop(KeyboardInterrupt):
    pass


def test_csv_mirror_logs_hparams_and_no_step_twice_after_a_resume(tiny_cfg, tmp_path):
    """Killed one iteration after its first checkpoint, then resumed: the mirror holds each step once, the same
    steps as curve.csv, and the resolved config as hyperparameters."""
    cfg = tiny_cfg("logger=csv")
    seen = {}

    def stop_after_checkpoint(event):
        if event.checkpoint is not None and "it" not in seen:
            seen["it"] = event.counters.iteration
        elif "it" in seen and event.counters.iteration == seen["it"] + 1:
            raise _Stop

    with pytest.raises(_Stop):
        run_cell(cfg, tmp_path / "cell", callback=stop_after_checkpoint)
    scalars = tmp_path / "cell" / "logs" / "csv" / "scalars"
    before = pd.read_csv(scalars / f"{names.LOSS_OBJECTIVE}.csv", header=None, names=["frames", "value"])
    run_cell(cfg, tmp_path / "cell")
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    mirrored = pd.read_csv(scalars / f"{names.LOSS_OBJECTIVE}.csv", header=None, names=["frames", "value"])
    assert len(before) == seen["it"] + 1  # the step after the checkpoint was mirrored before the kill
    assert mirrored.frames.is_unique
    assert mirrored.frames.tolist() == curve[curve.metric == names.LOSS_OBJECTIVE].frames.tolist()
    hparams = (tmp_path / "cell" / "logs" / "csv" / "texts").glob("hparams*")
    text = "".join(p.read_text() for p in hparams)
    assert "algo.lr: 0.0001" in text and "env.train_horizon: 256" in text
