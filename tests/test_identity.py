"""Cell identity (peglab.cells.identity): a folder per config, readable where short, runtime keys never split a cell."""

from __future__ import annotations

import pytest

from peglab.cells import identity
from peglab.cli import cell_dir


def test_overrides_are_what_differs_from_the_defaults_identity_keys_only():
    defaults = {"algo": {"name": "ppo_tc", "lr": 1e-4}, "seed": 0, "threads": "auto", "env": {"num_envs": 16}}
    config = {"algo": {"name": "ppo_tc", "lr": 3e-4}, "seed": 5, "threads": "2", "env": {"num_envs": 16}}
    assert identity.overrides(config, defaults) == {"algo.lr": 3e-4}  # seed is in the name, threads is runtime


@pytest.mark.parametrize("over,suffix", [
    ({}, ""),
    ({"algo.lr": 0.0003}, "-algo.lr=0.0003"),
    ({"env.K1_range": [-0.02, 0.02], "net.init": "torch_default"}, "-env.K1_range=[-0.02,0.02],net.init=torch_default"),
    ({"a": 1, "b": 2, "c": 3}, "-a=1,b=2,c=3"),  # three short overrides: readable
    ({"env.name": "a/b"}, "-cfg"),  # not filesystem-safe: a hash
])
def test_suffix_is_readable_when_short_and_safe_else_a_hash(over, suffix):
    got = identity.suffix(over)
    assert got.startswith(suffix) and (suffix != "-cfg" or len(got) == len("-cfg") + 8)
    assert suffix == "-cfg" or got == suffix


def test_the_hash_depends_on_every_override_and_not_on_their_order():
    five = {"a": 1, "b": 2, "c": 3, "d": 4, "e": 5}
    a = identity.suffix(five)
    assert a == identity.suffix(dict(reversed(five.items()))) != identity.suffix({**five, "e": 6})


def test_three_swept_overrides_are_readable_in_the_folder_name():
    over = {"algo.lr": 0.0003, "net.init": "torch_default", "env.K_sur_range": [1.0, 62.0]}
    assert identity.suffix(over) == "-algo.lr=0.0003,env.K_sur_range=[1.0,62.0],net.init=torch_default"


def test_what_does_not_fit_goes_into_a_hash_after_the_readable_part():
    six = {"algo.lr": 0.0003, "algo.gamma": 0.95, "env.dt": 0.001, "env.w_du": 0.25, "scale.episodes": 64,
           "env.name": "a b"}  # six overrides, one not safe in a folder name
    got = identity.suffix(six)
    # the first four safe ones by key, then a hash of all six
    assert got.startswith("-algo.gamma=0.95,algo.lr=0.0003,env.dt=0.001,env.w_du=0.25,cfg")
    assert len(got) == len("-algo.gamma=0.95,algo.lr=0.0003,env.dt=0.001,env.w_du=0.25,cfg") + 8
    long = {"algo.lr": 0.0003, "env.K1_range": [0.001] * 30}  # 100+ characters: the long one is hashed
    assert identity.suffix(long).startswith("-algo.lr=0.0003,cfg")
    worst = {f"section.a_rather_long_key_number_{i}": [0.123456789] * 3 for i in range(40)}
    name = identity.cell_name({"algo": {"name": "cppo_robust"}, "net": {"actor": 512, "critic": 512},
                               "seed": 10**9 - 1}, worst)
    assert len(name.encode()) <= 255 and "/" not in name and " " not in name


@pytest.mark.parametrize("a,b", [
    ({"a": "1,b=2"}, {"a": 1, "b": 2}),  # a string holding `,` and `=` never reads as two overrides
    ({"a": "0.5"}, {"a": 0.5}),  # a string reading as a number
    ({"a": "null"}, {"a": None}),
    ({"a": 1}, {"a": 1.0}),
    ({"a": [1, 2]}, {"a": "[1,2]"}),
    ({"k": 1, "l": 2, "m": 3, "n": 4, "o": 5}, {"k": 1, "l": 2, "m": 3, "n": 4, "o": 6}),  # same shown part
    ({"k": 1, "l": 2, "m": 3, "n": 4}, {"k": 1, "l": 2, "m": 3, "n": 4, "o": 5}),
    ({"a": "x" * 120}, {"a": "y" * 120}),
])
def test_different_overrides_never_give_one_name(a, b):
    assert identity.suffix(a) != identity.suffix(b)


def test_distinct_overrides_of_a_small_grid_give_distinct_names():
    values = [0, 1, 0.5, "x", "1", None, True, [0], [0, 1], "a,b", "a=b"]
    keys = ["algo.lr", "env.dt", "scale.episodes"]
    overs = [{}]
    for key in keys:
        overs = [{**o, key: v} for o in overs for v in [*values, "absent"]]
    overs = [{k: v for k, v in o.items() if v != "absent"} for o in overs]
    names = {identity.suffix(o) for o in overs}
    assert len(names) == len(overs) == 12 ** 3


def test_a_folder_named_by_the_previous_suffix_is_still_the_cell(tmp_path):
    """Cells named before issue 23 (more than two overrides: `-cfg<hash>`) are found under their old name as
    long as their config is this cell's: resumed there, never retrained under the new name."""
    from peglab.cells.store import CellFiles
    from peglab.cli import compose
    from peglab.config import to_dict

    overrides = ["algo.lr=3e-4", "env.dt=0.001", "scale.episodes=64", f"out_dir={tmp_path}"]
    new = cell_dir(overrides)
    assert new.name == "ppo_tc-net32c32-seed0-algo.lr=0.0003,env.dt=0.001,scale.episodes=64"
    over = {"algo.lr": 0.0003, "env.dt": 0.001, "scale.episodes": 64}
    old = new.with_name("ppo_tc-net32c32-seed0" + identity._legacy_suffix(over))
    assert old.name.startswith("ppo_tc-net32c32-seed0-cfg") and old != new
    CellFiles(old).prepare(to_dict(compose(overrides)))
    assert cell_dir(overrides) == old
    assert cell_dir([*overrides, "threads=2"]) == old  # a runtime key is the same cell
    assert cell_dir([*overrides, "algo.gamma=0.9"]).name.endswith("algo.gamma=0.9,algo.lr=0.0003,env.dt=0.001,"
                                                                  "scale.episodes=64")  # another cell
    CellFiles(new).prepare(to_dict(compose(overrides)))  # both exist: the new name wins
    assert cell_dir(overrides) == new


def test_an_old_hash_folder_holding_another_config_is_not_the_cell(tmp_path):
    from peglab.cells.store import CellFiles
    from peglab.cli import compose
    from peglab.config import to_dict

    overrides = ["algo.lr=3e-4", "env.dt=0.001", "scale.episodes=64", f"out_dir={tmp_path}"]
    new = cell_dir(overrides)
    over = {"algo.lr": 0.0003, "env.dt": 0.001, "scale.episodes": 64}
    old = new.with_name("ppo_tc-net32c32-seed0" + identity._legacy_suffix(over))
    CellFiles(old).prepare(to_dict(compose([*overrides[:-2], "scale.episodes=48", overrides[-1]])))
    assert cell_dir(overrides) == new


def test_generalize_finds_the_training_cell_under_its_old_hash_name(tmp_path):
    """peglab.jobs.generalize.training_cell_dir and the replicate group's folders agree with the training
    cell's folder, old names included."""
    from peglab.cells import identity as ident
    from peglab.cells.store import CellFiles
    from peglab.cli import compose
    from peglab.config import to_dict
    from peglab.jobs.generalize import training_cell_dir

    overrides = ["name=paper", "algo.lr=3e-4", "env.dt=0.001", "scale.episodes=64", f"out_dir={tmp_path}"]
    over = {"algo.lr": 0.0003, "env.dt": 0.001, "scale.episodes": 64}
    train = compose(overrides)
    old = tmp_path / "paper" / "tiny" / ("ppo_tc-net32c32-seed0" + ident._legacy_suffix(over))
    CellFiles(old).prepare(to_dict(train))
    gen = compose(["experiment=generalization", "seed=0", *overrides])
    assert training_cell_dir(gen, over) == old
    assert ident.group_folders(old.parent, {**to_dict(train), "seed": [0, 1]}, over) == \
        [old.name, "ppo_tc-net32c32-seed1-algo.lr=0.0003,env.dt=0.001,scale.episodes=64"]


def test_runtime_keys_never_split_a_cell_and_a_default_value_is_no_override():
    plain = cell_dir([])
    assert plain.name == "ppo_tc-net32c32-seed0"
    assert cell_dir(["threads=2", "progress=none", "logger=csv", "device=cpu", "restart=true",
                     "scale.seeds=[3,4]"]) == plain
    assert cell_dir(["algo.lr=1e-4"]) == plain  # the default, typed differently
    assert cell_dir(["algo.lr=3e-4"]).name == "ppo_tc-net32c32-seed0-algo.lr=0.0003"
    assert cell_dir(["algo=cppo", "net=512c32", "seed=4"]).name == "cppo-net512c32-seed4"
    assert cell_dir(["experiment=generalization", "algo.lr=3e-4", "seed=0"]).parts[-2:] == \
        ("generalization", "ppo_tc-net32c32-seed0-algo.lr=0.0003")
    # a preset's job is a replicate group: its own folder holds the Hydra record, the cells sit beside it
    assert cell_dir(["experiment=generalization", "algo.lr=3e-4"]).parts[-3:] == \
        ("generalization", "groups", "ppo_tc-net32c32-seeds0_1-algo.lr=0.0003")


def test_a_cell_written_before_a_key_was_added_still_matches_its_config():
    """algo.constraint.lam_range (cppo_lam) came after C-PPO cells were written: an old config.yaml without it is
    the same cell as today's config, whose value is the old behaviour (lam fixed); another value is a change."""
    from peglab.algos.cppo import ConstraintConfig
    from peglab.cells.store import ADDED_KEYS, config_diff
    from peglab.cli import compose
    from peglab.config import to_dict

    assert ADDED_KEYS["algo.constraint.lam_range"] == ConstraintConfig().lam_range
    new = to_dict(compose(["algo=cppo"]))
    old = to_dict(compose(["algo=cppo"]))
    del old["algo"]["constraint"]["lam_range"]
    assert config_diff(old, new) == [] and config_diff(new, old) == []
    wider = to_dict(compose(["algo=cppo_lam"]))
    assert "algo.constraint.lam_range" in config_diff(old, wider)
    assert config_diff(to_dict(compose([])), to_dict(compose([]))) == []  # no constraint section: nothing added
    # algo.value_clip_rule came later too: its old behaviour is baselines' max
    old = to_dict(compose([]))
    del old["algo"]["value_clip_rule"]
    assert ADDED_KEYS["algo.value_clip_rule"] == "max" == compose([]).algo.value_clip_rule
    assert config_diff(old, to_dict(compose([]))) == []
    assert config_diff(old, to_dict(compose(["algo.value_clip_rule=clipped"]))) == ["algo.value_clip_rule"]


def test_override_key_is_the_dotted_key_whatever_the_prefix():
    assert [identity.override_key(o) for o in ("algo.lr=3e-4", "+a.b=1", "~a.b", "++x=[1,2]", "k=a=b")] == \
        ["algo.lr", "a.b", "a.b", "x", "k"]
