"""Cell identity (peglab.identity): a folder per config, readable where short, runtime keys never split a cell."""

from __future__ import annotations

import pytest

from peglab import identity
from peglab.cli import cell_dir


def test_overrides_are_what_differs_from_the_defaults_identity_keys_only():
    defaults = {"algo": {"name": "ppo_tc", "lr": 1e-4}, "seed": 0, "threads": "auto", "env": {"num_envs": 16}}
    config = {"algo": {"name": "ppo_tc", "lr": 3e-4}, "seed": 5, "threads": "2", "env": {"num_envs": 16}}
    assert identity.overrides(config, defaults) == {"algo.lr": 3e-4}  # seed is in the name, threads is runtime


@pytest.mark.parametrize("over,suffix", [
    ({}, ""),
    ({"algo.lr": 0.0003}, "-algo.lr=0.0003"),
    ({"env.K1_range": [-0.02, 0.02], "net.init": "torch_default"}, "-env.K1_range=[-0.02,0.02],net.init=torch_default"),
    ({"a": 1, "b": 2, "c": 3}, "-cfg"),  # three overrides: a hash
    ({"env.name": "a/b"}, "-cfg"),  # not filesystem-safe: a hash
])
def test_suffix_is_readable_when_short_and_safe_else_a_hash(over, suffix):
    got = identity.suffix(over)
    assert got.startswith(suffix) and (suffix != "-cfg" or len(got) == len("-cfg") + 8)


def test_the_hash_depends_on_every_override_and_not_on_their_order():
    a = identity.suffix({"a": 1, "b": 2, "c": 3})
    assert a == identity.suffix({"c": 3, "b": 2, "a": 1}) != identity.suffix({"a": 1, "b": 2, "c": 4})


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
