"""Failure classes from hand-built error tails (W = 1000, dt = 0.002); the tail ring buffer; class counts."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from peglab.envs.peg import PEG
from peglab.evaluation.failures import (
    CLASSES,
    DRIFTING,
    OSCILLATING,
    STUCK,
    FailureThresholds,
    TailRecorder,
    class_counts,
    classify_tails,
    tail_features,
    thresholds_for,
)

W, DT = 1000, 0.002
T = torch.arange(W, dtype=torch.float64) * DT  # time within the window, 0 .. 1.998 s
ALT = (-1.0) ** torch.arange(W, dtype=torch.float64)  # +1, -1, +1, ...


def tail(e_x: torch.Tensor | float = 0.0, e_f: torch.Tensor | float = 0.0) -> torch.Tensor:
    """One trajectory's tail [1, W, 2] from per-channel signals (a float is a constant)."""
    x = torch.as_tensor(e_x, dtype=torch.float64).expand(W)
    f = torch.as_tensor(e_f, dtype=torch.float64).expand(W)
    return torch.stack((x, f), dim=-1).unsqueeze(0)


def noise(std: float, seed: int) -> torch.Tensor:
    return std * torch.randn(W, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def sine(hz: float) -> torch.Tensor:
    return torch.sin(2 * math.pi * hz * T)


# name -> (tail, class); every case is also run in one batch below.
CASES = {
    "damped_oscillation": (tail(e_f=-0.5 + 0.5 * torch.exp(-T / 1.0) * sine(5.0)), OSCILLATING),
    "growing_oscillation": (tail(e_f=0.05 * torch.exp(T / 0.5) * sine(5.0)), OSCILLATING),
    "period2_force": (tail(e_f=0.3 * ALT), OSCILLATING),
    "period2_position": (tail(e_x=0.01 * ALT), OSCILLATING),
    "slow_oscillation_position": (tail(e_x=0.02 + 0.01 * sine(2.5)), OSCILLATING),  # 200-step period
    "ramp_force": (tail(e_f=0.3 + 0.3 * T / T[-1]), DRIFTING),
    "windup_position": (tail(e_x=0.01 * torch.exp(T / 1.0)), DRIFTING),
    "constant_force_with_noise": (tail(e_f=0.5 + noise(1e-4, 0)), STUCK),
    "constant_both": (tail(e_x=0.03, e_f=-0.4), STUCK),
    "ramp_with_small_ripple": (tail(e_f=0.3 + 0.3 * T / T[-1] + 0.01 * ALT + 0.01 * sine(5.0)), DRIFTING),
    "windup_with_small_ripple": (tail(e_x=0.01 * torch.exp(T / 1.0) + 0.0005 * ALT), DRIFTING),
}


DEFAULT = thresholds_for(PEG)  # the peg's two channels (x, f)


def classify_one(t: torch.Tensor, thresholds: FailureThresholds = DEFAULT) -> str:
    (c,) = classify_tails(t, thresholds).tolist()
    return CLASSES[c]


@pytest.mark.parametrize("name", list(CASES))
def test_each_case_gets_its_class(name):
    t, expected = CASES[name]
    assert classify_one(t) == expected


def test_batch_gives_per_row_classes_and_float32_matches():
    batch = torch.cat([t for t, _ in CASES.values()])
    expected = [CLASSES.index(c) for _, c in CASES.values()]
    out = classify_tails(batch, DEFAULT)
    assert out.dtype == torch.int64 and out.shape == (len(CASES),)
    assert out.tolist() == expected
    assert classify_tails(batch.float(), DEFAULT).tolist() == expected
    # reversed order: no row depends on its neighbours
    assert classify_tails(batch.flip(0), DEFAULT).tolist() == expected[::-1]


def test_features_by_hand():
    f = tail_features(torch.cat([CASES["ramp_force"][0], CASES["period2_force"][0], CASES["windup_position"][0]]),
                      DEFAULT)
    # a pure ramp: the line explains everything, its change is the ramp's 0.3
    assert f.residual_rms[0].tolist() == pytest.approx([0.0, 0.0], abs=1e-12)
    assert f.change[0].tolist() == pytest.approx([0.0, 0.3], abs=1e-12)
    # +-0.3 every step: W - 1 sign changes; each (+, -) pair adds -0.3 to sum(t_c e), so the fitted slope is
    # -0.3 (W / 2) / sum(t_c^2), sum(t_c^2) = W (W^2 - 1) / 12, a change of 0.0018 across the window
    slope = 0.3 * (W / 2) / (W * (W**2 - 1) / 12)
    assert f.change[1].tolist() == pytest.approx([0.0, slope * (W - 1)], rel=1e-9)
    assert f.residual_rms[1, 1].item() == pytest.approx(0.3, rel=1e-5)
    assert f.crossings[1].tolist() == [0, W - 1]
    # the wind-up's residual is large (above the x amplitude threshold) but convex: 2 sign changes only,
    # so it is min_crossings that keeps it out of the oscillating class
    assert f.residual_rms[2, 0].item() > DEFAULT.osc_amplitude[0]
    assert f.crossings[2, 0].item() == 2


def test_hysteresis_band_keeps_ripple_on_a_curved_drift_out():
    t, _ = CASES["windup_with_small_ripple"]
    assert classify_one(t) == DRIFTING
    # without the band the ripple flips the residual's sign many times near its two zeros
    assert classify_one(t, replace(DEFAULT, crossing_band=0.0)) == OSCILLATING


def test_thresholds_decide_the_class():
    t, _ = CASES["period2_position"]  # residual RMS 0.01
    assert classify_one(t, replace(DEFAULT, osc_amplitude=(0.02, 0.02))) == STUCK
    t, _ = CASES["ramp_force"]  # change 0.3
    assert classify_one(t, replace(DEFAULT, drift_change=(0.002, 0.5))) == STUCK
    t = tail(e_f=0.3 * sine(0.5))  # one period in the window: 3 sign changes, too few for an oscillation
    assert tail_features(t, DEFAULT).crossings[0, 1].item() == 3
    assert classify_one(t) == DRIFTING  # its fitted line tilts by more than 0.02
    assert classify_one(t, replace(DEFAULT, min_crossings=3)) == OSCILLATING


def test_oscillation_wins_over_drift_on_another_channel():
    t = tail(e_x=0.01 * ALT, e_f=0.3 + 0.3 * T / T[-1])
    assert classify_one(t) == OSCILLATING


def test_shape_errors():
    for bad in (torch.zeros(W, 2), torch.zeros(3, W, 3), torch.zeros(3, W), torch.zeros(3, W, 2, 1)):
        with pytest.raises(ValueError, match=r"\[N, W, C\].*C = 2"):
            classify_tails(bad, DEFAULT)
    with pytest.raises(ValueError, match="W >= 2"):
        classify_tails(torch.zeros(3, 1, 2), DEFAULT)
    with pytest.raises(ValueError, match="non-finite errors in 1 of 2"):
        classify_tails(torch.cat([tail(e_f=float("nan")), tail()]), DEFAULT)
    with pytest.raises(ValueError, match="osc_amplitude"):
        FailureThresholds(osc_amplitude=(), drift_change=(0.002,))
    with pytest.raises(ValueError, match="min_crossings"):
        replace(DEFAULT, min_crossings=0)


def test_one_channel_tails_classify_with_the_tasks_own_thresholds():
    """A one-channel task (the motor's angle) classifies its tails by its own scales, as the peg's channel x."""
    from peglab.envs.motor import MOTOR

    cases = ("period2_position", "slow_oscillation_position", "windup_position", "windup_with_small_ripple")
    t = torch.cat([CASES[c][0] for c in cases] + [tail(e_x=0.05)])  # signals in the x channel alone
    one = classify_tails(t[..., :1], thresholds_for(MOTOR))
    assert one.tolist() == [CLASSES.index(c) for c in (OSCILLATING, OSCILLATING, DRIFTING, DRIFTING, STUCK)]
    with pytest.raises(ValueError, match=r"C = 1 channels"):
        classify_tails(t, thresholds_for(MOTOR))


def test_recorder_ring_order_by_hand():
    rec = TailRecorder(n=2, window=5, device="cpu", channels=2)
    with pytest.raises(RuntimeError, match="before any push"):
        rec.tail()
    buf = rec.buffer
    for k in range(1, 4):  # fewer pushes than the window
        rec.push(torch.tensor([[k, 10 * k], [-k, -10 * k]], dtype=torch.float32))
    early = rec.tail()
    assert early.tolist() == [[[1, 10], [2, 20], [3, 30]], [[-1, -10], [-2, -20], [-3, -30]]]
    for k in range(4, 8):  # 7 pushes in all: steps 3..7 remain
        rec.push(torch.tensor([[k, 10 * k], [-k, -10 * k]], dtype=torch.float32))
    out = rec.tail()
    assert out.shape == (2, 5, 2)
    assert out[0].tolist() == [[3, 30], [4, 40], [5, 50], [6, 60], [7, 70]]
    assert out[1].tolist() == [[-3, -30], [-4, -40], [-5, -50], [-6, -60], [-7, -70]]
    assert rec.buffer is buf and buf.shape == (2, 5, 2)  # preallocated, never grown
    assert early[0, :, 0].tolist() == [1, 2, 3]  # tails are copies: later pushes leave them alone
    out[0, 0, 0] = 99.0
    assert rec.tail()[0, 0, 0].item() == 3
    with pytest.raises(ValueError, match=r"\[2, 2\]"):
        rec.push(torch.zeros(3, 2))


def test_recorder_feeds_the_classifier():
    rec = TailRecorder(n=2, window=W, device="cpu", channels=2)
    for k in range(W + 300):
        rec.push(torch.tensor([[0.0, 0.3 * (-1) ** k], [0.02, -0.5]]))
    assert classify_tails(rec.tail(), DEFAULT).tolist() == [CLASSES.index(OSCILLATING), CLASSES.index(STUCK)]


def test_class_counts_by_hand():
    classes = torch.tensor([0, 1, 2, 2, 0, 1, 2])
    failed = torch.tensor([True, False, True, True, False, True, False])
    assert class_counts(classes, failed) == {OSCILLATING: 1, DRIFTING: 1, STUCK: 2}
    assert class_counts(classes, torch.zeros(7, dtype=torch.bool)) == {OSCILLATING: 0, DRIFTING: 0, STUCK: 0}
    with pytest.raises(ValueError, match="shape"):
        class_counts(classes, failed[:3])
    with pytest.raises(ValueError, match="bool"):
        class_counts(classes, failed.int())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_float32_matches_cpu():
    batch = torch.cat([t for t, _ in CASES.values()]).float()
    out = classify_tails(batch.cuda(), DEFAULT)
    assert out.device.type == "cuda"
    assert out.cpu().tolist() == classify_tails(batch, DEFAULT).tolist()
    rec = TailRecorder(n=1, window=5, device="cuda", channels=2)
    for k in range(7):
        rec.push(torch.tensor([[k, -k]], dtype=torch.float32, device="cuda", channels=2))
    assert rec.tail().cpu()[0, :, 0].tolist() == [2, 3, 4, 5, 6]
