"""threads=auto: a cell's share of the cores, for training only from width 128 on (peglab.runtime.threads)."""

from __future__ import annotations

import pytest
import torch

from peglab.cli import compose
from peglab.runtime.threads import CellThreads, cell_threads, parse, torch_threads, usable_cores


@pytest.mark.parametrize("threads,width,parallel,cores,expected", [
    ("auto", 32, 1, 2, CellThreads(train=1, evaluate=1)),  # a lone narrow cell: one thread (small ops everywhere)
    ("auto", 127, 1, 2, CellThreads(train=1, evaluate=1)),
    ("auto", 128, 1, 2, CellThreads(train=2, evaluate=2)),  # wide enough for the update and the audit to split
    ("auto", 512, 1, 16, CellThreads(train=16, evaluate=16)),
    ("auto", 512, 2, 2, CellThreads(train=1, evaluate=1)),  # as many cells as cores: one thread each
    ("auto", 512, 3, 2, CellThreads(train=1, evaluate=1)),  # more cells than cores: still one, never zero
    ("auto", 256, 4, 16, CellThreads(train=4, evaluate=4)),
    ("auto", 32, 4, 16, CellThreads(train=1, evaluate=1)),
    ("3", 32, 8, 2, CellThreads(train=3, evaluate=3)),  # a fixed count is used as given, everywhere
    (2, 512, 1, 16, CellThreads(train=2, evaluate=2)),
    ("0", 512, 1, 16, CellThreads(train=0, evaluate=0)),  # 0: torch's own default, untouched
    ("AUTO", 32, 1, 2, CellThreads(train=1, evaluate=1)),
])
def test_cell_threads(threads, width, parallel, cores, expected):
    assert cell_threads(threads, width=width, parallel_cells=parallel, cores=cores) == expected


@pytest.mark.parametrize("trajectories,width,expected", [
    (8, 32, 1), (64, 512, 1), (999, 32, 1),  # a small batch: one thread, whatever the width
    (1000, 32, 2), (8000, 32, 2), (8000, 512, 2),  # from ROLLOUT_SPLIT_MIN on: the cell's share
])
def test_the_rollout_takes_the_share_from_a_thousand_trajectories(trajectories, width, expected):
    got = cell_threads("auto", width=width, cores=2, eval_trajectories=trajectories)
    assert got.rollout == expected
    assert cell_threads("3", width=width, cores=2, eval_trajectories=trajectories).evaluate == 3  # fixed: as given
    assert got.rollouts == expected and cell_threads("3", width=width, cores=2).rollouts == 3  # unset: evaluate's


@pytest.mark.parametrize("bad", ["-1", "two", "1.5", ""])
def test_bad_threads_name_the_key_and_what_is_allowed(bad):
    with pytest.raises(ValueError, match=r"config key 'threads' = .* is invalid: auto, or a thread count >= 0"):
        parse(bad)


def test_config_default_is_auto_and_a_count_composes_as_text():
    assert compose([]).threads == "auto"
    assert compose(["threads=2"]).threads == "2"


def test_usable_cores_follows_affinity_and_slurm(monkeypatch):
    monkeypatch.delenv("SLURM_CPUS_PER_TASK", raising=False)
    affinity = usable_cores()
    assert affinity >= 1
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "1")
    assert usable_cores() == 1
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", str(affinity + 5))
    assert usable_cores() == affinity  # never more than this process may run on


def test_torch_threads_sets_and_restores():
    before = torch.get_num_threads()
    other = 2 if before == 1 else 1
    with torch_threads(other):
        assert torch.get_num_threads() == other
    assert torch.get_num_threads() == before
    with torch_threads(0):
        assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), torch_threads(other):
        raise RuntimeError
    assert torch.get_num_threads() == before


def test_a_cell_records_and_uses_its_threads(tiny_cfg, tmp_path, monkeypatch):
    """Training runs with the training count, each audit with the evaluation count, each rollout with the rollout
    count; provenance says all three."""
    import json

    import peglab.evaluation.protocol as protocol
    import peglab.jobs.group as jobs
    import peglab.learning.ppo as ppo
    from peglab import names

    seen = {}
    real_eval, real_update, real_rollout = protocol._evaluate_group, ppo.ppo_update, protocol.rollout

    def spy_eval(*args, **kwargs):
        seen.setdefault("evaluate", set()).add(torch.get_num_threads())
        return real_eval(*args, **kwargs)

    def spy_rollout(*args, **kwargs):
        seen.setdefault("rollout", set()).add(torch.get_num_threads())
        return real_rollout(*args, **kwargs)

    def spy_update(*args, **kwargs):
        seen.setdefault("train", set()).add(torch.get_num_threads())
        return real_update(*args, **kwargs)

    monkeypatch.setattr(protocol, "_evaluate_group", spy_eval)
    monkeypatch.setattr(ppo, "ppo_update", spy_update)
    monkeypatch.setattr(protocol, "rollout", spy_rollout)
    monkeypatch.setattr(jobs, "cell_threads", lambda *a, **k: CellThreads(train=1, evaluate=2, rollout=3))
    before = torch.get_num_threads()
    jobs.run_cell(tiny_cfg("threads=auto"), tmp_path / "cell", parallel_cells=3)
    assert seen == {"train": {1}, "evaluate": {2}, "rollout": {3}}
    assert torch.get_num_threads() == before  # the caller's setting comes back
    run = json.loads((tmp_path / "cell" / names.PROVENANCE_FILE).read_text())["runs"][-1]
    assert run["threads"] == "auto" and run["parallel_cells"] == 3
    assert run["torch_threads"] == {"train": 1, "evaluate": 2, "rollout": 3}
