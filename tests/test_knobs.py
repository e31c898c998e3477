"""`peglab knobs`: a policy read as a controller at the goal, hand-checked on known parameters, and end to end."""

from __future__ import annotations

import math

import pandas as pd
import pytest
import torch

from peglab import names
from peglab.cli import knobs
from peglab.jobs import run_cell
from peglab.learning.policy import build_actor, gaussian_head


def test_cppo_knobs_are_its_parameters(tiny_cfg):
    """At r = 0 a fresh monotone net has N'(0) = 1 and N(0) = 0 (zero biases), so the slope is exactly
    h_lo + (h_hi - h_lo) m with m = sigmoid(mix) = alpha0, du/dsigma = lam du/de, and u(0, 0) = b."""
    cfg = tiny_cfg("algo=cppo")
    actor = build_actor(cfg, torch.device("cpu"))
    mean = gaussian_head(actor).mean
    with torch.no_grad():
        mean.b.copy_(torch.tensor([1.5, -0.25]))
        gaussian_head(actor).log_std.copy_(torch.tensor([math.log(0.5), math.log(0.25)]))
    k = knobs.policy_knobs(actor, integral=True)
    lam, h_lo, span = mean.lam.tolist(), mean.h_lo.tolist(), mean.h_span.tolist()
    alpha = cfg.algo.constraint.alpha0
    assert k["m_x"] == pytest.approx(alpha) and k["m_f"] == pytest.approx(alpha)
    assert k["kp_x"] == pytest.approx(h_lo[0] + span[0] * alpha, rel=1e-5)
    assert k["kp_f"] == pytest.approx(h_lo[1] + span[1] * alpha, rel=1e-5)
    assert k["ki_x"] == pytest.approx(lam[0] * k["kp_x"], rel=1e-5)
    assert k["ki_f"] == pytest.approx(lam[1] * k["kp_f"], rel=1e-5)
    assert (k["u0_x"], k["u0_z"]) == (pytest.approx(1.5), pytest.approx(-0.25))
    assert k["cross"] == 0.0  # no cross terms, by construction
    assert (k["std_x"], k["std_z"]) == (pytest.approx(0.5), pytest.approx(0.25))


def test_mlp_knobs_are_the_jacobian_at_zero(tiny_cfg):
    """A tanh MLP with zero biases is linear to first order at 0: its Jacobian is the product of its weights."""
    cfg = tiny_cfg("algo=ppo_tc", "net=16")
    actor = build_actor(cfg, torch.device("cpu"))
    net = gaussian_head(actor).mean.net
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin in linears:
            lin.bias.zero_()
    w = linears[0].weight.detach()
    for lin in linears[1:]:
        w = lin.weight.detach() @ w  # [2 actions, 4 inputs: e_x, e_f, sigma_x, sigma_f]
    k = knobs.policy_knobs(actor, integral=True)
    assert k["kp_x"] == pytest.approx(float(w[0, 0]), rel=1e-5, abs=1e-7)
    assert k["kp_f"] == pytest.approx(float(w[1, 1]), rel=1e-5, abs=1e-7)
    assert k["ki_x"] == pytest.approx(float(w[0, 2]), rel=1e-5, abs=1e-7)
    assert k["ki_f"] == pytest.approx(float(w[1, 3]), rel=1e-5, abs=1e-7)
    off = w[[0, 1, 0, 1], [1, 0, 3, 2]].abs().max()
    assert k["cross"] == pytest.approx(float(off), rel=1e-5)
    assert (k["u0_x"], k["u0_z"]) == (0.0, 0.0)
    no_sigma = knobs.policy_knobs(build_actor(tiny_cfg("algo=ppo", "net=16"), torch.device("cpu")), integral=False)
    assert "ki_x" not in no_sigma and "kp_x" in no_sigma


def test_knobs_of_a_sweep_folder_reach_the_report(tiny_cfg, tmp_path, capsys):
    """Trained cells -> knobs.csv (one row per checkpoint mark and knob) -> the aggregator's figure and table."""
    from peglab.aggregate.__main__ import main as aggregate_main

    sweep = tmp_path / "paper" / "tiny"
    run_cell(tiny_cfg("algo=cppo"), sweep / "cppo-net32c32-seed0")
    assert knobs.main([str(sweep)]) == 0
    table = pd.read_csv(sweep / names.KNOBS_FILE)
    assert set(table["episode"]) == {16, 32} and set(table["cell"]) == {"cppo-net32c32-seed0"}
    assert len(table) == 2 * 11  # two marks x (u0 2, kp 2, ki 2, cross, std 2, m 2)
    assert (table[table["knob"] == "cross"]["value"] == 0).all()
    assert aggregate_main([str(sweep)]) in (0, 1)
    report = (sweep / "report" / "report.md").read_text()
    assert "## The stability arms' policies, read as controllers" in report and "| cppo 3x32 | 32 |" in report
    assert (sweep / "report" / "knobs_stability.png").stat().st_size > 0
    for ckpt in (sweep / "cppo-net32c32-seed0" / names.CHECKPOINT_DIR).glob("ep000016-*.pt"):
        ckpt.unlink()  # as a resumed run keeps only its latest checkpoint: the other mark's rows stay
    assert knobs.main([str(sweep)]) == 0
    assert set(pd.read_csv(sweep / names.KNOBS_FILE)["episode"]) == {32}
    assert "skipped mark 16" in capsys.readouterr().err
