"""Every config file composes; bad input fails before any work with a message naming the key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from peglab.algos import LEARNERS
from peglab.cli import CONF_DIR, compose
from peglab.config import RunConfig

CONF = Path(CONF_DIR)
GROUPS = {g: sorted(p.stem for p in (CONF / g).glob("*.yaml"))
          for g in ("env", "algo", "net", "scale", "experiment")}


@pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts])
def test_every_config_file_composes(group, option):
    cfg = compose([f"{group}={option}"])
    assert isinstance(cfg, RunConfig)
    if group == "net":
        actor, _, critic = option.partition("c")
        assert (cfg.net.actor, cfg.net.critic) == (int(actor), int(critic or actor))
    elif group in ("algo", "scale", "env"):
        assert getattr(cfg, group).name == option
    elif group == "experiment":  # the paper's presets share one pool of cells; landscape has its own folder
        assert cfg.name == ("landscape" if option == "landscape" else "paper")


def test_defaults_are_the_papers_settings():
    cfg = compose()
    a = cfg.algo
    assert (cfg.algo.name, cfg.net.actor, cfg.net.depth, cfg.seed) == ("ppo_tc", 32, 3, 0)
    assert (a.entropy_coeff, a.lr, a.vf_coef, a.max_grad_norm, a.gamma, a.lmbda) == (0.0, 1e-4, 1.0, 0.5, 0.99, 0.95)
    assert (a.num_minibatches, a.clip_epsilon, a.num_epochs, a.frames_per_batch) == (4, 0.1, 10, 2048)
    ppo = LEARNERS["ppo"].settings_of(a)  # PPO's settings, typed: their derived values
    assert cfg.steps_per_env == 128 and ppo.minibatch_size == 512 and ppo.critic_coeff == 0.5
    assert (cfg.env.train_horizon, cfg.env.test_horizon, cfg.env.dt) == (4000, 8000, 0.002)


def test_landscape_experiment_selects_the_pi_job():
    cfg = compose(["experiment=landscape", "landscape.n_p=3"])
    assert (cfg.job, cfg.algo.name, cfg.landscape.n_p) == ("landscape", "pi", 3)
    with pytest.raises(ValueError, match="'algo'"):
        compose(["experiment=landscape", "algo=ppo_tc"])


def test_overrides_reach_the_typed_config():
    cfg = compose(["algo=ppo", "net=64", "seed=3", "env.num_envs=8", "net.critic=16"])
    assert (cfg.algo.name, cfg.algo.integral_input, cfg.net.actor, cfg.net.critic) == ("ppo", False, 64, 16)
    assert (cfg.seed, cfg.env.num_envs, cfg.steps_per_env) == (3, 8, 256)


@pytest.mark.parametrize("override,words", [
    ("env.num_envz=3", "Could not override 'env.num_envz'; Key 'num_envz' not in 'PegConfig'; full_key: env.num_envz"),
    ("sede=1", "Could not override 'sede'; Key 'sede' not in 'RunConfig'"),
    ("env.num_envs=abc", "Value 'abc' of type 'str' could not be converted to Integer; full_key: env.num_envs"),
    ("algo.lr=fast", "Value 'fast' of type 'str' could not be converted to Float; full_key: algo.lr"),
    ("algo=foo", "Could not find 'algo/foo'; available options: cppo, cppo_lam, cppo_robust, pi, ppo, ppo_tc"),
    ("net=33", "Could not find 'net/33'; available options: 16, 32, 64, 128, 256, 512, 512c32"),
    ("scale.presets=[overfit]", "'scale.presets[0]' = 'overfit' is invalid: allowed values are stability, "
     "terminal_constraint, overfitting, generalization"),
    ("scale.presets=[generalization]", "config key 'scale.presets' = ['generalization'] is invalid: generalization "
     "evaluates the checkpoints of cells a preset listed with it must train: list one of ['stability', "
     "'overfitting'] too"),
    ("algo.name=foo", "config key 'algo.name' = 'foo' is invalid: allowed values are ppo, ppo_tc, cppo, "
     "cppo_robust, cppo_lam, pi"),
])
def test_composition_errors_name_the_key(override, words):
    """A typo'd key, a wrong type or an unknown option: one ValueError line, as the command line prints it."""
    with pytest.raises(ValueError) as info:
        compose([override])
    assert words in str(info.value)


def test_cli_reports_bad_values_before_work(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "peglab", "env.num_envs=0", f"out_dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "config key 'env.num_envs' = 0 is invalid: must be > 0" in proc.stderr
    assert not list(tmp_path.rglob("curve.csv")) and not list(tmp_path.rglob("config.yaml"))


def test_cli_reports_typos_before_work(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "peglab", "algo.lrr=1", f"out_dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "lrr" in proc.stderr
    assert not any(tmp_path.iterdir())


def test_cli_shows_the_composed_config():
    proc = subprocess.run([sys.executable, "-m", "peglab", "net=64", "--cfg", "job"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0
    assert "actor: 64" in proc.stdout and "name: ppo_tc" in proc.stdout


def test_the_config_and_the_aggregator_import_no_torch():
    """The schema, its validation, the algorithm registry and the aggregator are torch-free (STYLE.md)."""
    code = ("import sys, peglab.config, peglab.algos, peglab.cells.identity, peglab.aggregate.__main__; "
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_every_algo_option_has_a_registry_entry_and_back():
    from peglab.algos import ALGOS

    options = {p.stem for p in (Path(CONF_DIR) / "algo").glob("*.yaml")}
    assert options == set(ALGOS)
    for name, entry in ALGOS.items():
        cfg = compose([f"algo={name}"])
        assert cfg.algo.name == name
        assert not entry.needs_integral or cfg.algo.integral_input
        assert (cfg.algo.constraint is not None) == (entry.certified is not None)
        given = {k for k in LEARNERS["ppo"].keys if getattr(cfg.algo, k) is not None}  # PPO's keys only where PPO
        assert given == (set(LEARNERS["ppo"].keys) if entry.learner == "ppo" else set()), name
