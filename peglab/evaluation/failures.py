"""Classify failed test trajectories as oscillating, drifting or stuck from the tail of their signed errors.

A trajectory fails when its final error exceeds the evaluation's threshold; this module says *how* it fails. The
input is the last W steps of the signed error e = (e_x, e_f) of each trajectory, [N, W, 2] (`TailRecorder` keeps it
during the rollout in a fixed ring buffer). Per trajectory and channel, in float64:

1. fit the least-squares line a + b t over the window (t the step index) and take the residual r = e - (a + b t);
2. `residual_rms` = RMS of r: the size of whatever is not a trend (an oscillation, noise, curvature);
3. `crossings` = sign changes of r, counted with hysteresis: r must leave the band [-h, h] on the other side to
   count, h = `crossing_band` x `osc_amplitude`, so noise around a zero of r cannot add changes;
4. `change` = |b| (W - 1): how far the fitted line moves across the window.

Classes, first match wins: oscillating if any channel has residual_rms > osc_amplitude AND crossings >=
min_crossings; else drifting if any channel has change > drift_change; else stuck (a steady offset). The residual
of a convex or concave trend (e.g. an exponential wind-up) minus its line changes sign at most twice, an S-shaped
one at most three times, so min_crossings = 4 keeps a curved drift out of the oscillating class; it also means
an oscillation needs 1.5 to 2 periods inside the window (period <= ~W/2 steps is always enough: 1 s for W = 1000
at dt = 0.002); a slower one reads as drifting or stuck.

Thresholds are per channel, each task's (`thresholds_for`, from `peglab.envs.Task.tail_scales`: for the peg's (x, f)
position errors matter at 0.01 and force errors are O(1), so its force thresholds are 10x the position ones).
Everything is vectorised over N and runs on the tail's device; peak memory is a few float64/int64 copies of the tail
(~0.6 GB for N = 8000, W = 1000).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

from peglab import names

CLASSES = names.FAILURE_CLASSES
OSCILLATING, DRIFTING, STUCK = CLASSES


@dataclass(frozen=True)
class FailureThresholds:
    # RMS of the residual about the fitted line, per channel (a sine of amplitude A has RMS A / sqrt(2))
    osc_amplitude: tuple[float, ...]
    # |change| of the fitted line across the window, per channel: a trend that moves the error by this within W
    drift_change: tuple[float, ...]
    # Sign changes of the residual needed for an oscillation: a curved monotone drift gives at most 3 (see above).
    min_crossings: int = 4
    # Hysteresis half-width as a fraction of osc_amplitude: a residual must swing by more than osc_amplitude
    # (from +h to -h) to count a change, which any qualifying symmetric oscillation does (its peak exceeds its
    # RMS) and a ripple of RMS below ~0.35 x osc_amplitude on a curved drift does not. 0 counts plain sign changes.
    crossing_band: float = 0.5

    def __post_init__(self) -> None:
        for name in ("osc_amplitude", "drift_change"):
            value = getattr(self, name)
            if len(value) < 1 or not all(v > 0 for v in value):
                raise ValueError(f"FailureThresholds.{name}={value!r}: must be positive values, one per channel")
        if self.min_crossings < 1:
            raise ValueError(f"FailureThresholds.min_crossings={self.min_crossings!r}: must be >= 1")
        if self.crossing_band < 0:
            raise ValueError(f"FailureThresholds.crossing_band={self.crossing_band!r}: must be >= 0")


def thresholds_for(task) -> FailureThresholds:
    """A task's thresholds (`peglab.envs.Task.tail_scales`, per channel), the other settings as defaulted here."""
    return FailureThresholds(osc_amplitude=tuple(task.tail_scales), drift_change=tuple(task.tail_scales))


class TailFeatures(NamedTuple):
    residual_rms: torch.Tensor  # [N, 2] float64, RMS of the residual about the fitted line
    crossings: torch.Tensor  # [N, 2] int64, sign changes of the residual (with hysteresis)
    change: torch.Tensor  # [N, 2] float64, |slope| x (W - 1) of the fitted line


def _check_tail(tail: torch.Tensor, thresholds: FailureThresholds) -> None:
    channels = len(thresholds.osc_amplitude)
    if tail.dim() != 3 or tail.shape[2] != channels or len(thresholds.drift_change) != channels:
        raise ValueError(f"tail must have shape [N, W, C] (the signed error over the last W steps), C = {channels} "
                         f"channels as the thresholds give, got {list(tail.shape)}")
    if tail.shape[1] < 2:
        raise ValueError(f"tail must have W >= 2 steps to fit a line, got shape {list(tail.shape)}")
    if tail.is_complex() or tail.dtype == torch.bool:
        raise ValueError(f"tail must be a real-valued tensor, got dtype {tail.dtype}")


def tail_features(tail: torch.Tensor, thresholds: FailureThresholds) -> TailFeatures:
    """The per-channel features `classify_tails` thresholds, for a tail [N, W, C]."""
    _check_tail(tail, thresholds)
    y = tail.to(torch.float64)
    n_rows, w, _ = y.shape
    if not bool(torch.isfinite(y).all()):
        bad = int((~torch.isfinite(y)).flatten(1).any(1).sum())
        raise ValueError(f"tail has non-finite errors in {bad} of {n_rows} trajectories")
    steps = torch.arange(w, device=y.device, dtype=torch.float64)
    tc = (steps - (w - 1) / 2).view(1, w, 1)  # centred time: intercept and slope decouple
    slope = (tc * y).sum(1, keepdim=True) / (tc * tc).sum()
    resid = y - y.mean(1, keepdim=True) - slope * tc
    rms = resid.pow(2).mean(1).sqrt()
    change = slope.squeeze(1).abs() * (w - 1)

    # Schmitt trigger: +1 above the band, -1 below it, 0 inside; forward-fill the 0s with the last side left.
    band = thresholds.crossing_band * torch.tensor(thresholds.osc_amplitude, device=y.device, dtype=torch.float64)
    side = (resid > band).to(torch.int8) - (resid < -band).to(torch.int8)
    idx = torch.where(side != 0, steps.to(torch.int64).view(1, w, 1), -1)
    last = idx.cummax(1).values
    filled = torch.where(last >= 0, side.gather(1, last.clamp(min=0)), 0)
    crossings = ((filled[:, 1:] != filled[:, :-1]) & (filled[:, :-1] != 0)).sum(1)
    return TailFeatures(residual_rms=rms, crossings=crossings, change=change)


def classify_tails(tail: torch.Tensor, thresholds: FailureThresholds) -> torch.Tensor:
    """Class index into CLASSES per trajectory, int64 [N], for a signed error tail [N, W, C] (see module doc)."""
    f = tail_features(tail, thresholds)
    amp = torch.tensor(thresholds.osc_amplitude, device=f.residual_rms.device, dtype=torch.float64)
    drift = torch.tensor(thresholds.drift_change, device=f.change.device, dtype=torch.float64)
    oscillating = ((f.residual_rms > amp) & (f.crossings >= thresholds.min_crossings)).any(1)
    drifting = (f.change > drift).any(1)
    out = torch.full(oscillating.shape, CLASSES.index(STUCK), dtype=torch.int64, device=oscillating.device)
    out[drifting] = CLASSES.index(DRIFTING)
    out[oscillating] = CLASSES.index(OSCILLATING)  # last: oscillation wins over a trend
    return out


class TailRecorder:
    """The last `window` steps of an [n, channels] error, in a preallocated ring buffer [n, window, channels]."""

    def __init__(self, n: int, window: int, device: torch.device | str, channels: int,
                 dtype: torch.dtype = torch.float32) -> None:
        if n < 1 or window < 1 or channels < 1:
            raise ValueError(f"TailRecorder needs n, window and channels >= 1, got n={n}, window={window}, "
                             f"channels={channels}")
        self.n, self.window, self.channels = n, window, channels
        self.buffer = torch.zeros(n, window, channels, device=device, dtype=dtype)
        self.steps = 0  # pushes so far; the next one goes to slot steps % window

    def push(self, e: torch.Tensor) -> None:
        """Record this step's error e, [n, channels] (copied into the buffer)."""
        if e.shape != (self.n, self.channels):
            raise ValueError(f"push expects the error of shape [{self.n}, {self.channels}], got {list(e.shape)}")
        self.buffer[:, self.steps % self.window].copy_(e)
        self.steps += 1

    def tail(self) -> torch.Tensor:
        """The recorded errors, [n, min(steps, window), channels], oldest first (a new tensor, not a view)."""
        if self.steps == 0:
            raise RuntimeError("TailRecorder.tail() called before any push()")
        if self.steps < self.window:
            return self.buffer[:, : self.steps].clone()
        start = self.steps % self.window  # slot of the oldest step
        return torch.cat((self.buffer[:, start:], self.buffer[:, :start]), dim=1)


def class_counts(classes: torch.Tensor, failed: torch.Tensor) -> dict[str, int]:
    """How many failed trajectories fall in each class: classes int [N] (indices into CLASSES), failed bool [N]."""
    if classes.dim() != 1 or failed.shape != classes.shape:
        raise ValueError(f"classes and failed must both have shape [N], got {list(classes.shape)} and "
                         f"{list(failed.shape)}")
    if failed.dtype != torch.bool:
        raise ValueError(f"failed must be a bool tensor, got dtype {failed.dtype}")
    picked = classes[failed].to(torch.int64)
    if picked.numel() and (picked.min() < 0 or picked.max() >= len(CLASSES)):
        raise ValueError(f"classes must be indices in [0, {len(CLASSES)}), got values outside it")
    counts = torch.bincount(picked.cpu(), minlength=len(CLASSES))
    return {name: int(counts[i]) for i, name in enumerate(CLASSES)}
