"""The algorithm registry, honestly: each algorithm names the learner that trains it (PPO's, or none for a policy
evaluated as built), its config holds that learner's settings and no other's, the audit reaches an algorithm's
certified set through its registry entry, and every field of an entry is read somewhere. Cells written before
algorithms had learners (a PI cell's config.yaml held PPO's settings) still read as the same cells."""

from __future__ import annotations

import ast
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from conftest import TINY

from peglab import names
from peglab.algos import LEARNERS, REGISTRY, Algorithm, Learner, register, register_learner, spec
from peglab.algos.cppo import ConstraintConfig
from peglab.algos.registry import audit_reference, unread_keys, without_unread
from peglab.cells.store import CellFiles, config_diff
from peglab.cli import compose
from peglab.cli.compose import compose_job
from peglab.config import to_dict
from peglab.evaluation.protocol import audit_bounds
from peglab.jobs import run_cell
from peglab.schema.validation import from_dict, validate
from peglab.stability.bounds import certified_bounds

PACKAGE = Path(__file__).resolve().parents[1] / "peglab"
FIXTURES = Path(__file__).resolve().parent / "fixtures" / "main-d58fa7a"
PPO_KEYS = set(LEARNERS["ppo"].keys)


# ------------------------------------------------------------------------------------------- every field read
def _attributes_read() -> set[str]:
    """Every attribute name peglab's source reads (`x.name` in a load context), anywhere in the package."""
    read = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
                read.add(node.attr)
    return read


@pytest.mark.parametrize("cls", [Algorithm, Learner])
def test_every_field_of_a_registry_entry_is_read_somewhere(cls):
    read = _attributes_read()
    unread = [f.name for f in dataclasses.fields(cls) if f.name not in read]
    assert not unread, f"{cls.__name__} fields nothing in peglab/ reads: {unread} (drop them, or read them)"
    assert not hasattr(Algorithm, "constrained")  # one name for "certifies a set": `certified`


# ------------------------------------------------------------------------------------------- the learner entry
def test_each_algorithm_names_its_learner():
    assert {name: a.learner for name, a in REGISTRY.items()} == {
        "ppo": "ppo", "ppo_tc": "ppo", "cppo": "ppo", "cppo_robust": "ppo", "cppo_lam": "ppo", "pi": None}
    assert [a.trained for a in REGISTRY.values()] == [a.learner is not None for a in REGISTRY.values()]
    assert LEARNERS["ppo"].update == "peglab.learning.ppo:build_update"


def test_an_algorithm_with_an_unknown_learner_is_refused():
    with pytest.raises(ValueError, match="learner 'nope' is not registered"):
        register(Algorithm("toy_nope", "a toy", mean="peglab.algos.ppo_mean:build", learner="nope"))
    assert "toy_nope" not in REGISTRY


def test_a_learner_whose_settings_lack_the_collectors_batch_is_refused():
    @dataclass
    class NoBatch:
        lr: float = 0.1

    with pytest.raises(ValueError, match="must hold frames_per_batch"):
        register_learner(Learner("toy_nobatch", NoBatch, update="x:y"))
    assert "toy_nobatch" not in LEARNERS


@dataclass
class ToySettings:
    """A toy learner's settings: two of PPO's keys (the schema holds every registered learner's keys)."""

    frames_per_batch: int = 0
    lr: float = 0.0


class ToyUpdate:
    """Plain Adam on the mean's squared command over the batch's states: no PPO anywhere."""

    calls = 0

    def __init__(self, cfg, group, device, compiled):
        self.params = group.params()
        self.actor = group.actor
        self.optim = torch.optim.Adam(self.params, lr=cfg.algo.lr)

    def __call__(self, batch, generators):
        ToyUpdate.calls += 1
        from peglab.learning.policy import gaussian_head

        frames = batch.reshape(len(generators), -1)  # [K, frames]: each seed's own rows, as the group's nets take
        loc, _ = gaussian_head(self.actor)(*(frames.get(k) for k in self.actor.in_keys))
        loss = loc.pow(2).mean()
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        return {names.LOSS_OBJECTIVE: [float(loss.detach())] * len(generators)}


def test_a_toy_learner_trains_a_cell_through_the_registry(tmp_path, monkeypatch):
    """train.py asks the algorithm's learner for its update: a toy learner with its own update trains a cell,
    and its algorithm's config holds its two settings and none of PPO's others (set, they are refused)."""
    learner = Learner("toy", ToySettings, update=ToyUpdate)
    monkeypatch.setitem(LEARNERS, "toy", learner)
    monkeypatch.setitem(REGISTRY, "toy_mlp", Algorithm("toy_mlp", "an MLP mean trained by the toy learner",
                                                       mean="peglab.algos.ppo_mean:build", learner="toy"))
    assert set(unread_keys("toy_mlp")) == PPO_KEYS - {"frames_per_batch", "lr"}
    base = compose([*TINY, "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]"])
    algo = dataclasses.replace(base.algo, name="toy_mlp", lr=1e-2, **dict.fromkeys(unread_keys("toy_mlp")))
    cfg = validate(dataclasses.replace(base, algo=algo))
    with pytest.raises(ValueError, match=r"'algo.clip_epsilon' = 0.1 is invalid: algo=toy_mlp is trained by toy, "
                                         "which has no such setting"):
        validate(dataclasses.replace(cfg, algo=dataclasses.replace(algo, clip_epsilon=0.1)))
    ToyUpdate.calls = 0
    run_cell(cfg, tmp_path / "cell")
    assert ToyUpdate.calls == 16 * 256 // 2048  # one update per collected batch of 2048 frames
    curve = pd.read_csv(tmp_path / "cell" / names.CURVE_FILE)
    assert (curve.metric == names.LOSS_OBJECTIVE).sum() == ToyUpdate.calls
    assert not (curve.metric == names.CLIP_FRACTION).any()  # PPO's statistics: PPO did not run
    written = yaml.safe_load((tmp_path / "cell" / names.CONFIG_FILE).read_text())["algo"]
    assert {"frames_per_batch", "lr"} <= set(written) and not (PPO_KEYS - {"frames_per_batch", "lr"}) & set(written)


def test_a_cell_of_an_algorithm_without_learner_is_never_trained(tiny_cfg, tmp_path):
    from peglab.jobs.train import start_group

    cfg = tiny_cfg("algo=pi")
    with pytest.raises(ValueError, match="algo=pi has no learner: it is evaluated as built"):
        start_group([cfg], [CellFiles(tmp_path / "cell")], torch.device("cpu"), False)


# ------------------------------------------------------------------------------- PPO's settings where PPO trains
def test_pi_config_holds_no_learner_settings():
    cfg = compose(["algo=pi"])
    assert all(getattr(cfg.algo, k) is None for k in PPO_KEYS)
    assert set(to_dict(cfg)["algo"]) == {"name", "integral_input", "constraint", "pi"}  # its config.yaml's
    assert cfg.steps_per_env == 0  # it collects nothing


@pytest.mark.parametrize("key,value", [("lr", "3e-4"), ("clip_epsilon", "0.2"), ("frames_per_batch", "1024")])
def test_a_learner_setting_given_to_pi_is_refused_naming_the_key(key, value):
    with pytest.raises(ValueError, match=rf"config key 'algo.{key}' = .* is invalid: algo=pi is evaluated as built, "
                                         r"not trained: it has no learner settings \(drop the key\)"):
        compose(["algo=pi", f"algo.{key}={value}"])


def test_a_ppo_setting_missing_for_a_ppo_algorithm_is_refused_naming_it():
    cfg = compose(["algo=cppo"])
    with pytest.raises(ValueError, match=r"config key 'algo.gamma' = None is invalid: algo=cppo is trained by ppo, "
                                         "which reads it"):
        validate(dataclasses.replace(cfg, algo=dataclasses.replace(cfg.algo, gamma=None)))


def test_ppo_keys_keep_working_for_ppo_algorithms():
    cfg = compose(["algo=cppo_robust", "algo.lr=3e-4", "algo.clip_epsilon=0.2"])
    assert (cfg.algo.lr, cfg.algo.clip_epsilon, cfg.algo.num_epochs) == (3e-4, 0.2, 10)
    assert LEARNERS["ppo"].settings_of(cfg.algo).minibatch_size == 512


# ------------------------------------------------------------------------- cells written before learners existed
MAIN_TINY = ["env.train_horizon=256", "env.test_horizon=512", "scale.episodes=16", "scale.checkpoint_marks=[16]",
             "scale.eval_marks=[16]", "scale.eval_trajectories=32", "progress=none", "threads=1", "audit.samples=500",
             "name=fix"]
# config.yaml of three cells written at d58fa7a (before learners), with the overrides and the folder they ran in
MAIN_CELLS = {
    "pi": (["algo=pi"], "pi-net32c32-seed0-audit.samples=500,env.test_horizon=512,env.train_horizon=256,"
                        "scale.checkpoint_marks=[16],cfgc12bb443"),
    "cppo": (["algo=cppo"], "cppo-net32c32-seed0-audit.samples=500,env.test_horizon=512,env.train_horizon=256,"
                            "scale.checkpoint_marks=[16],cfgc12bb443"),
    "ppo_tc": (["algo=ppo_tc", "algo.lr=0.0003"], "ppo_tc-net32c32-seed0-algo.lr=0.0003,audit.samples=500,"
                                                  "env.test_horizon=512,env.train_horizon=256,cfgb9b4150a"),
}


@pytest.mark.parametrize("algo", list(MAIN_CELLS))
def test_a_cell_written_before_learners_is_the_same_cell(algo, tmp_path):
    """Same folder name, the same config (no key reads as changed: it resumes, a done one is not rerun), and its
    config.yaml reads back as the config composed now; a PI cell's PPO keys are dropped, nothing else."""
    overrides, folder = MAIN_CELLS[algo]
    old = yaml.safe_load((FIXTURES / f"{algo}.config.yaml").read_text())
    job = compose_job([*MAIN_TINY, *overrides, f"out_dir={tmp_path}"])
    assert job.run_dir.name == folder  # the identity, hence the folder, is unchanged
    new = to_dict(job.config)
    assert config_diff(old, new) == []
    assert config_diff(to_dict(from_dict(old)), new) == []
    dropped = set(old["algo"]) - set(new["algo"])
    assert dropped == (PPO_KEYS - {"value_clip_rule"} if algo == "pi" else set())  # d58fa7a's: that key came later
    assert without_unread(old) == ({**old, "algo": new["algo"]} if algo == "pi" else old)
    cell = CellFiles(job.run_dir)
    cell.root.mkdir(parents=True)
    cell.config.write_text(yaml.safe_dump(old, sort_keys=False))
    cell.prepare(new)  # no "holds a run with a different config"


def test_a_changed_ppo_setting_still_reads_as_changed():
    old = yaml.safe_load((FIXTURES / "ppo_tc.config.yaml").read_text())
    new = {**old, "algo": {**old["algo"], "lr": 0.001}}
    assert config_diff(old, new) == ["algo.lr"]


# ------------------------------------------------------------------------------- the audit's set, by the registry
def test_the_audit_takes_the_algorithms_own_certified_set_or_the_reference_one():
    assert audit_reference().name == "cppo"
    default = certified_bounds(compose().env, ConstraintConfig())
    for name in ("ppo_tc", "pi"):
        assert audit_bounds(compose([f"algo={name}"])) == default
    robust = compose(["algo=cppo_robust"])
    assert audit_bounds(robust) == certified_bounds(robust.env, robust.algo.constraint) != default


def test_a_toy_certified_algorithm_is_audited_against_its_own_set(tiny_cfg, tmp_path, monkeypatch):
    """The PI controller registered once more, certifying a set its position gain kp_x = 10 leaves (h_hi of about
    8.3): its cell's audit counts every draw not certified, where PI against the reference set counts none."""
    narrow = lambda env, section: certified_bounds(env, ConstraintConfig(theta=[0.2, 0.9]))  # noqa: E731
    pi = spec("pi")
    monkeypatch.setitem(REGISTRY, "pi_narrow", dataclasses.replace(pi, name="pi_narrow", certified=narrow))
    from peglab.envs import TASKS

    peg = TASKS["peg"]  # the peg task declares the toy's set derived for it (its section), as C-PPO's is
    monkeypatch.setitem(TASKS, "peg", dataclasses.replace(peg, certifies=(*peg.certifies, pi.section)))
    base = tiny_cfg("algo=pi")
    cfg = validate(dataclasses.replace(base, algo=dataclasses.replace(base.algo, name="pi_narrow")))
    assert audit_bounds(cfg).h_hi[0] < 10 < audit_bounds(base).h_hi[0]
    run_cell(cfg, tmp_path / "narrow")
    run_cell(base, tmp_path / "pi")
    frac = {}
    for cell in ("narrow", "pi"):
        a = pd.read_csv(tmp_path / cell / names.AUDIT_FILE)
        frac[cell] = a[(a.metric == "not_certified") & (a.distribution == "train")].value.item()
    assert frac == {"narrow": 1.0, "pi": 0.0}
