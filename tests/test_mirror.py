"""Optional training-curve mirrors through TorchRL's loggers."""

from __future__ import annotations

import importlib.util

import pandas as pd
import pytest

from peglab import names
from peglab.train import run_cell


def test_csv_mirror_copies_the_training_curve(tiny_cfg, tmp_path):
    run_cell(tiny_cfg("logger=csv", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]"),
             tmp_path / "cell")
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    scalars = tmp_path / "cell" / "logs" / "csv" / "scalars"
    for metric in (names.TRAIN_RETURN, names.LOSS_OBJECTIVE, f"{names.EVAL_RETURN}/train"):
        mirrored = pd.read_csv(scalars / f"{metric}.csv", header=None, names=["frames", "value"])
        rows = curve[curve.metric == metric]
        assert mirrored.frames.tolist() == rows.frames.tolist(), metric
        assert mirrored.value.to_numpy() == pytest.approx(rows.value.to_numpy()), metric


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
