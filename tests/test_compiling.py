"""The compiled path (`compile=true`, peglab.runtime.compiling) and the fast tanh (peglab.learning.activations).

Compiled code computes the same functions in another float order: a compiled group must agree with the eager group
after two iterations within the tolerance tests/test_groups.py allows for a seed alone against the seed in a group,
a seed must stay independent of its group compiled too, and a compiled cell killed and resumed must write the very
tables of an uninterrupted compiled cell.
"""

from __future__ import annotations

import signal
import subprocess
import sys

import pandas as pd
import pytest
import torch
from test_groups import RTOL, max_rel_diff, two_iterations
from test_reliability import KILL_CELL, _cell, _start, _wait_for_rows

from peglab import names
from peglab.cli import compose
from peglab.evaluation.rollout import rollout
from peglab.learning.activations import Tanh, tanh
from peglab.learning.policy import build_actor, mean_module
from peglab.runtime import compiling


# ------------------------------------------------------------------------------------------------ the fast tanh
def test_tanh_is_within_2e_7_of_the_exact_tanh_everywhere():
    x = torch.linspace(-30, 30, 600_001, dtype=torch.float64)
    err = (tanh(x.float()).double() - torch.tanh(x)).abs().max().item()
    assert err < 2e-7, err  # torch.tanh's own float32 error is 5.4e-8; 2 sigmoid(2x) - 1 measured 1.78e-7
    assert tanh(torch.tensor([0.0, 50.0, -50.0])).tolist() == [0.0, 1.0, -1.0]


def test_tanh_gradients_are_tanhs_eager_under_vmap_jacrev_and_twice():
    x = torch.randn(64, 8, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(tanh(x).sum(), x, create_graph=True)
    assert torch.allclose(g, 1 - torch.tanh(x) ** 2, atol=1e-12)
    (gg,) = torch.autograd.grad(g.sum(), x)  # the second derivative, -2 tanh (1 - tanh^2)
    assert torch.allclose(gg, -2 * torch.tanh(x) * (1 - torch.tanh(x) ** 2), atol=1e-12)
    w = torch.randn(3, 3, dtype=torch.float64)
    jac = torch.func.vmap(torch.func.jacrev(lambda v: tanh(w @ v)))(x.detach()[:5, :3])
    expected = torch.stack([(1 - torch.tanh(w @ v) ** 2)[:, None] * w for v in x.detach()[:5, :3]])
    assert torch.allclose(jac, expected, atol=1e-12)
    assert isinstance(mean_module(build_actor(compose([]), torch.device("cpu"))).net[1], Tanh)


# ------------------------------------------------------------------------------------------------ the key
@pytest.mark.parametrize("value, expected", [("auto", "auto"), ("true", True), ("False", False), (True, True)])
def test_compile_values(value, expected):
    assert compiling.parse(value) == expected


def test_a_bad_compile_value_names_the_key():
    with pytest.raises(ValueError, match=r"config key 'compile' = 'fast' is invalid: allowed values are auto, true"):
        compose(["compile=fast"])


def test_auto_compiles_long_training_runs_only():
    assert not compiling.resolve("auto", episodes=32, trained=True)  # scale=tiny, the unit tests
    assert compiling.resolve("auto", episodes=compiling.AUTO_MIN_EPISODES, trained=True)
    assert not compiling.resolve("auto", episodes=9000, trained=False, eval_steps=64 * 8000)  # PI, generalize
    assert not compiling.resolve("auto", episodes=0, trained=False, eval_steps=2000 * 8000)  # quick's: eager faster
    assert compiling.resolve("auto", episodes=0, trained=False, eval_steps=8000 * 8000)  # paper's 8000 trajectories
    assert compiling.resolve("true", episodes=1, trained=False) and not compiling.resolve("false", episodes=9000,
                                                                                         trained=True)
    assert not compiling.resolve(compose([]).compile, episodes=compose([]).scale.episodes, trained=True)


# ------------------------------------------------------------------------------------------------ equivalence
@pytest.mark.parametrize("algo", ["ppo_tc", "cppo"])
def test_a_compiled_group_agrees_with_the_eager_group(tmp_path, algo):
    eager = two_iterations(tmp_path / "e", [0, 1, 2], f"algo={algo}", "compile=false")
    compiled = two_iterations(tmp_path / "c", [0, 1, 2], f"algo={algo}", "compile=true")
    assert compiling.GRAPHS["update"] >= 2
    assert max_rel_diff(compiled, eager) < RTOL


def test_a_seed_is_independent_of_its_group_compiled(tmp_path):
    alone = two_iterations(tmp_path / "a", [2], "compile=true")
    assert max_rel_diff(two_iterations(tmp_path / "g", [0, 1, 2], "compile=true"), alone) < RTOL


@pytest.mark.parametrize("algo", ["ppo_tc", "cppo"])
def test_the_compiled_rollout_gives_the_eager_metrics(algo):
    cfg = compose([f"algo={algo}"])
    torch.manual_seed(3)
    policy = mean_module(build_actor(cfg, torch.device("cpu")))
    kw = dict(n=64, horizon=600, seed=11, distribution="shifted", integral_input=True, tail_window=200)
    eager, compiled = (rollout(policy, cfg.env, compile=c, **kw) for c in (False, True))
    for key, v in eager.items():
        scale = float(v.abs().max()) if v.is_floating_point() else 1.0
        assert (compiled[key].double() - v.double()).abs().max() <= 1e-5 * max(scale, 1.0), key


@pytest.mark.slow  # three processes, each compiling: CI runs it beside the fast suite
def test_a_killed_compiled_cell_resumes_to_the_uninterrupted_tables(tmp_path):
    extra = ["compile=true"]
    straight = tmp_path / "straight"
    assert subprocess.run([sys.executable, "-m", "peglab", *KILL_CELL, *extra, f"out_dir={straight}"],
                          capture_output=True, timeout=600).returncode == 0
    killed = tmp_path / "killed"
    proc = _start(killed, extra)
    _wait_for_rows(killed, 7, proc, timeout=300)  # after the checkpoint at episode 24 (iteration 6)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    proc = _start(killed, extra)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "resuming from" in err and "torch.compile: update graph 1 of 2" in err
    a, b = _cell(straight), _cell(killed)
    for table in (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE):
        pd.testing.assert_frame_equal(pd.read_csv(a / table), pd.read_csv(b / table), obj=table)


def _branchy(x):
    y = x * 2
    if y.sum() > 0:  # data-dependent: the warm-up below only ever takes this branch
        return y + 1
    return y - 1


def test_a_trusted_call_down_a_path_the_warm_up_never_took_is_made_again_with_full_guards(caplog):
    """What failed a 3x256 cell at episode ~70: dynamo refuses to compile under the unsafe stance. The call is made
    again with full guards (after `before_retry`), and later calls down either path trust their guards again."""
    import logging

    undone = []
    t = compiling.Trusted(compiling.maybe_compile(_branchy, "branchy", True), 2, True, name="branchy",
                          before_retry=lambda: undone.append(1))
    pos = torch.ones(3)
    for _ in range(3):
        assert torch.equal(t(pos), torch.full((3,), 3.0))
    with caplog.at_level(logging.INFO, logger="peglab"):
        assert torch.equal(t(-pos), torch.full((3,), -3.0))  # the other branch: compiled now, the right value
    assert t.retries == 1 and undone == [1]
    assert any("branchy took a path its warm-up did not" in m for m in caplog.messages)
    assert torch.equal(t(-pos), torch.full((3,), -3.0)) and torch.equal(t(pos), torch.full((3,), 3.0))
    assert t.retries == 1  # both paths known: no more retries
    with pytest.raises(ValueError):  # any other error is the caller's
        compiling.Trusted(lambda x: (_ for _ in ()).throw(ValueError("x")), 0, True)(pos)
