"""cppo_lam: C-PPO with the integral ratio lam learned within a range the LMI certifies (issue 33).

Its bounds by hand, its certificate by construction (whatever the parameters), the LMI that admits its range and
refuses a wider one, the audit's structure check on a learned lam, and a tiny cell that trains its lam and stays
certified. Its group form against its solo form is in tests/test_groups.py."""

from __future__ import annotations

import pandas as pd
import pytest
import torch
from conftest import defaults

from peglab import names
from peglab.algos.cppo import ConstraintConfig, certified_set
from peglab.algos.cppo_mean import build
from peglab.cli import compose
from peglab.jobs import run_cell
from peglab.stability.audit import as_state_fn
from peglab.stability.goal import policy_jacobian

pytest.importorskip("cvxpy")


def test_its_bounds_take_the_frozen_limit_at_the_largest_lam():
    """limit = (2 tau/dt - 1) / (kappa_max (1 + dt lam_hi / 2)), by hand: force 9 / (31 x 1.15) at lam_hi = 150."""
    env = defaults("env")
    b = certified_set(env, ConstraintConfig(lam_range=[0.1, 1.2]))
    assert b.learned_lam and b.lam == pytest.approx((23.9808, 125.0), rel=1e-5)
    assert b.lam_lo == pytest.approx((2.39808, 12.5), rel=1e-5)
    assert b.lam_hi == pytest.approx((28.7770, 150.0), rel=1e-5)
    assert b.z.limit == pytest.approx(9 / (31 * 1.15))
    assert b.x.limit == pytest.approx((2 * 0.0437 / 0.002 - 1) / (1 + 0.002 * 28.7770 / 2), rel=1e-5)
    assert b.h_hi == pytest.approx((0.9 * b.x.limit, 0.9 * b.z.limit))
    fixed = certified_set(env, ConstraintConfig())
    assert not fixed.learned_lam and fixed.lam_lo == fixed.lam_hi == fixed.lam


@pytest.mark.parametrize("lam_range,words", [
    ("[1.0,1.2]", "0 < lo < 1 < hi"),
    ("[0.1]", "0 < lo < 1 < hi"),
    ("[0.5,1.5]", "no common metric (rho < 1) certifies z: K_sur"),
    ("[0.1,3.0]", "no common metric (rho < 1) certifies x: K_sur [1, 1]"),
])
def test_a_range_the_lmi_cannot_certify_is_refused_naming_the_key(lam_range, words):
    with pytest.raises(ValueError, match=r"config key 'algo.constraint.lam_range'") as err:
        compose(["algo=cppo_lam", f"algo.constraint.lam_range={lam_range}"])
    assert words in str(err.value)


def test_the_registered_range_is_certified_on_both_channels():
    from peglab.stability.lmi import certify_lam_range

    cfg = compose(["algo=cppo_lam"])
    assert list(cfg.algo.constraint.lam_range) == [0.1, 1.2]
    assert certify_lam_range(certified_set(cfg.env, cfg.algo.constraint), cfg.env) == []


def test_the_certificate_holds_by_construction_whatever_the_parameters():
    """After random perturbations of every parameter, lam_mix pushed to both ends included: du/de in
    [h_lo, h_hi] per channel, du/dsigma = lam du/de with lam inside its range, cross terms exactly zero."""
    torch.manual_seed(0)
    cfg = compose(["algo=cppo_lam", "net=16"])
    mean = build(cfg)
    b = mean.bounds
    lo, hi = torch.tensor(b.h_lo, dtype=torch.float64), torch.tensor(b.h_hi, dtype=torch.float64)
    lam_lo, lam_hi = torch.tensor(b.lam_lo, dtype=torch.float64), torch.tensor(b.lam_hi, dtype=torch.float64)
    seen = []
    for shift in (-30.0, -2.0, 0.0, 2.0, 30.0):
        with torch.no_grad():
            for p in mean.parameters():
                p.add_(0.5 * torch.randn_like(p))
            mean.lam_mix.fill_(shift)
        S = torch.cat([torch.randn(2000, 2) * torch.tensor([1.0, 3.0]), torch.randn(2000, 2) * 0.05], -1)
        J = policy_jacobian(as_state_fn(mean, True), S).double()
        p, q = torch.diagonal(J[..., :2], dim1=-2, dim2=-1), torch.diagonal(J[..., 2:], dim1=-2, dim2=-1)
        assert (p >= lo * (1 - 1e-5)).all() and (p <= hi * (1 + 1e-5)).all()
        ratio = q / p
        lam = mean.integral_ratio().detach().double()
        torch.testing.assert_close(ratio, lam.expand_as(ratio), rtol=1e-5, atol=0)
        assert (lam >= lam_lo * (1 - 1e-6)).all() and (lam <= lam_hi * (1 + 1e-6)).all()
        assert float(J[:, 0, [1, 3]].abs().max().detach()) == 0 and float(J[:, 1, [0, 2]].abs().max().detach()) == 0
        seen.append(lam)
    assert float(seen[0][1]) == pytest.approx(b.z.lam_lo, rel=1e-6)  # the ends are reached, never passed
    assert float(seen[-1][1]) == pytest.approx(b.z.lam_hi, rel=1e-6)


def test_it_starts_at_the_nominal_lam_and_its_knobs_read_the_learned_ratio():
    """At initialisation it is cppo's mean but for h_hi (taken at lam_hi = 1.2 x the nominal: 0.5% lower)."""
    cppo, cppo_lam = compose(["algo=cppo", "net=16"]), compose(["algo=cppo_lam", "net=16"])
    torch.manual_seed(0)
    fixed = build(cppo)
    torch.manual_seed(0)
    learned = build(cppo_lam)
    span = (0.9 * 9 / (31 * 1.15) - 0.01) / (0.9 * 8 / 31 - 0.01)  # (h_hi - h_lo) at lam_hi over cppo's
    assert float(learned.h_span[1] / fixed.h_span[1]) == pytest.approx(span, rel=1e-5)
    with torch.no_grad():
        fixed.h_span.copy_(learned.h_span)
    S = torch.cat([torch.randn(64, 2), 0.05 * torch.randn(64, 2)], -1)
    torch.testing.assert_close(learned(S[:, :2], S[:, 2:]), fixed(S[:, :2], S[:, 2:]), rtol=1e-5, atol=1e-5)
    assert learned.knobs()["lam_rel_f"] == pytest.approx(1.0, abs=1e-6)
    with torch.no_grad():
        learned.lam_mix.fill_(-30.0)
    assert learned.knobs()["lam_rel_x"] == pytest.approx(0.1, rel=1e-6)  # the range's lower end


def test_a_tiny_cppo_lam_cell_learns_its_lam_and_the_audit_finds_it_certified(tiny_cfg, tmp_path):
    run_cell(tiny_cfg("algo=cppo_lam"), tmp_path / "cell")
    audit = pd.read_csv(tmp_path / "cell" / names.AUDIT_FILE)
    certified = audit[audit.metric == "not_certified"]
    assert len(certified) >= 2 and (certified.value == 0).all()
    ckpt = torch.load(sorted((tmp_path / "cell" / "checkpoints").glob("*.pt"))[-1], weights_only=True)
    lam_mix = [v for k, v in ckpt["actor"].items() if k.endswith("lam_mix")]
    assert len(lam_mix) == 1 and bool((lam_mix[0] != 0).any())  # PPO moved it (it starts at logit of 1/1.1)


def test_the_audit_checks_the_ratio_against_the_learned_range():
    """A cppo_lam mean at a tenth of the nominal lam: inside its own set (not_certified 0), outside cppo's fixed
    one (q = lam_nominal p fails on every state: not_certified 1)."""
    from peglab.stability.audit import audit_policy

    torch.manual_seed(0)
    cfg = compose(["algo=cppo_lam", "net=16", "audit.samples=400"])
    mean = build(cfg)
    with torch.no_grad():
        mean.lam_mix.fill_(-30.0)
    for constraint, expected in ((cfg.algo.constraint, 0.0), (ConstraintConfig(), 1.0)):
        result = audit_policy(mean, cfg.env, cfg.audit, integral_input=True,
                              bounds=certified_set(cfg.env, constraint), distribution="train", seed=5)
        assert result.fractions["not_certified"] == expected


def test_without_cvxpy_the_error_names_the_key_and_the_install(monkeypatch):
    import peglab.stability.lmi as lmi

    monkeypatch.setattr(lmi, "have_cvxpy", lambda: False)
    with pytest.raises(ValueError, match=r"config key 'algo.constraint.lam_range' = \[0.1, 1.2\] is invalid: a "
                       r"learned lam is certified by an LMI: .*pip install 'peglab\[certify\]'"):
        compose(["algo=cppo_lam"])
