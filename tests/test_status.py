"""`peglab status DIR` (peglab.cli.sweep.status_main): every sweep recorded at or below DIR, each cell's status
and identity overrides; exit 0 iff every cell is done, 2 when nothing is recorded there."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from peglab import names
from peglab.cells import identity
from peglab.cli import cell_dir
from peglab.cli.sweep import CellState, find_sweeps, format_states, status_main

ROOT = Path(__file__).resolve().parents[1]
# the smallest real sweep: 16 episodes of 256 steps per cell, two seeds
SWEEP = ["-m", "scale=tiny", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
         "env.train_horizon=256", "env.test_horizon=512", "scale.eval_trajectories=16", "audit.samples=500",
         "progress=none", "seed=0,1"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peglab", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def table(stdout: str) -> dict[str, list[str]]:
    """{cell folder: [status, the rest of its line]} of every table printed."""
    from peglab.cli.sweep import STATUS_ORDER

    rows = [ln.split(maxsplit=2) for ln in stdout.splitlines()]
    return {r[0]: r[1:] for r in rows if len(r) > 1 and r[1] in STATUS_ORDER}


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory) -> Path:
    """out_dir of a finished two-cell sweep (its sweep folder is <out_dir>/default/tiny)."""
    out = tmp_path_factory.mktemp("status")
    res = run(*SWEEP, f"out_dir={out}")
    assert res.returncode == 0, res.stderr[-3000:]
    return out


def test_status_of_the_out_dir_root_shows_both_cells_and_their_overrides(tiny_sweep):
    res = run("status", str(tiny_sweep))
    assert res.returncode == 0, res.stderr
    sweep = tiny_sweep / "default" / "tiny"
    lines = res.stdout.splitlines()
    assert lines[0].startswith(f"{sweep} (sweep-") and lines[0].endswith(".yaml):")
    assert lines[1].split() == ["cell", "status", "overrides", "detail"]
    assert lines[-1] == "2 cells: 2 done"
    over = ("audit.samples=500 env.test_horizon=512 env.train_horizon=256 scale.checkpoint_marks=[16] "
            "scale.episodes=16 scale.eval_marks=[16] scale.eval_trajectories=16")  # progress: runtime, no identity
    cells = [cell_dir([o for o in SWEEP[1:] if not o.startswith("seed=")] + [f"seed={s}", f"out_dir={tiny_sweep}"])
             for s in (0, 1)]
    assert table(res.stdout) == {c.name: ["done", over] for c in cells}
    for c in cells:  # the column is what the cell recorded
        assert identity.label(json.loads((c / names.PROVENANCE_FILE).read_text())["identity"]) == over
    # the sweep folder itself, through the module alias, gives the same table
    alias = subprocess.run([sys.executable, "-m", "peglab.status", str(sweep)], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
    assert alias.returncode == 0 and alias.stdout == res.stdout


def test_status_finds_every_sweep_below_a_folder_and_counts_them_all(tiny_sweep):
    """A second sweep recorded elsewhere under the root, never run: its cell is pending, so the exit is 1."""
    other = tiny_sweep / "other" / "tiny"
    (other / names.SWEEPS_DIR).mkdir(parents=True)
    record = {"overrides": ["name=other", "seed=5", "algo.lr=3e-4", f"out_dir={tiny_sweep}"], "params": {}}
    (other / names.SWEEPS_DIR / "sweep-00000000.yaml").write_text(yaml.safe_dump(record))
    try:
        res = run("status", str(tiny_sweep))
        assert res.returncode == 1, res.stderr
        headings = [ln for ln in res.stdout.splitlines() if ln.endswith(".yaml):")]
        assert [h.split()[0] for h in headings] == [str(tiny_sweep / "default" / "tiny"), str(other)]
        assert headings[1] == f"{other} (sweep-00000000.yaml):"
        states = table(res.stdout)
        assert states["ppo_tc-net32c32-seed5-algo.lr=0.0003"] == ["pending", "algo.lr=0.0003"]
        assert [s[0] for s in states.values()] == ["done", "done", "pending"]
        assert res.stdout.splitlines()[-1] == "2 sweeps, 3 cells: 2 done, 1 pending"
    finally:
        shutil.rmtree(tiny_sweep / "other")


def test_nothing_recorded_or_no_folder_is_exit_2_naming_the_command(tmp_path, capsys):
    (tmp_path / "a" / "cell").mkdir(parents=True)
    assert status_main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"peglab status: error: no cell folder and no sweep record (sweeps/) at or below {tmp_path}")
    assert status_main([str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err == f"peglab status: error: {tmp_path / 'missing'} is not a folder\n"


def test_cells_outside_any_sweep_are_listed_and_counted_as_aggregate_counts_them(tmp_path, capsys):
    """A plain run's cell, an interrupted one and an API run's, in folders with no sweep record: status lists each
    with its state, and its count is the aggregator's."""
    from peglab.aggregate.cells import find_cells
    from tests.test_aggregate import make_cell

    base = tmp_path / "default" / "tiny"
    make_cell(base / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=[-70.0] * 20, errors={10: [0.01] * 4})
    make_cell(base / "ppo_tc-net32c32-seed1", "ppo_tc", 1, returns=[-70.0] * 5, errors={}, done=False)
    make_cell(tmp_path / "api-example" / "tiny" / "cppo-net32c32-seed0", "cppo", 0, returns=[-70.0] * 20,
              errors={10: [0.01] * 4})
    assert status_main([str(tmp_path)]) == 1  # not every cell is done
    out = capsys.readouterr().out
    assert out.startswith(f"{tmp_path} (cells outside any sweep record):")
    states = table(out)
    assert states["default/tiny/ppo_tc-net32c32-seed0"][0] == "done"
    assert states["default/tiny/ppo_tc-net32c32-seed1"][0] in ("running", "interrupted")
    assert states["api-example/tiny/cppo-net32c32-seed0"][0] == "done"
    assert out.splitlines()[-1] == "3 cells: 2 done, 1 " + states["default/tiny/ppo_tc-net32c32-seed1"][0]
    assert len(find_cells(tmp_path)) == 3  # what `peglab aggregate` reads there
    assert status_main([str(base / "ppo_tc-net32c32-seed0")]) == 0  # a cell folder itself
    assert "1 cells: 1 done" in capsys.readouterr().out


def test_find_sweeps_searches_every_depth_but_not_cells_or_hidden_folders(tmp_path):
    for folder in ("sweeps", "paper/quick/sweeps", "default/tiny/sweeps", "x/y/z/sweeps",
                   ".trash/sweeps", "default/tiny/cell/sub/sweeps"):
        (tmp_path / folder).mkdir(parents=True)
    (tmp_path / "default" / "tiny" / "cell" / names.CONFIG_FILE).write_text("seed: 0\n")
    assert find_sweeps(tmp_path) == sorted([tmp_path, tmp_path / "default" / "tiny", tmp_path / "paper" / "quick",
                                            tmp_path / "x" / "y" / "z"])
    assert find_sweeps(tmp_path / "paper" / "quick") == [tmp_path / "paper" / "quick"]


def test_the_table_has_an_overrides_column_only_when_a_cell_has_overrides():
    states = [CellState("a-seed0", names.DONE, overrides="algo.lr=0.0003"),
              CellState("a-seed1", names.FAILED, "ValueError: boom")]
    assert format_states(states).splitlines() == [
        "cell     status       overrides       detail",
        "a-seed0  done         algo.lr=0.0003",
        "a-seed1  failed                       ValueError: boom",
        "2 cells: 1 done, 1 failed"]
    assert format_states([CellState("b-seed0", "pending")]).splitlines() == [
        "cell     status       detail", "b-seed0  pending", "1 cells: 1 pending"]


def test_a_relaunch_with_other_runtime_keys_keeps_the_sweeps_record(tmp_path):
    """Resuming a sweep with another thread share (as `peglab reproduce` does) or on another device rewrites its
    record, holding the latest launch; another definition (an identity key, a preset's params) gets its own."""
    from omegaconf import OmegaConf

    from peglab.cli.sweep import write_record

    def record(overrides, params=None):
        cfg = OmegaConf.create({"hydra": {"overrides": {"task": overrides}, "sweeper": {"params": params},
                                          "runtime": {"choices": {"experiment": "overfitting"}},
                                          "sweep": {"dir": str(tmp_path)}}})
        return write_record(cfg)

    first = record(["experiment=overfitting", "threads=2", "seed=1"])
    again = record(["experiment=overfitting", "threads=1", "device=cpu", "seed=1"])
    assert again == first and first.name.startswith("overfitting-")
    assert yaml.safe_load(first.read_text())["overrides"][1:3] == ["threads=1", "device=cpu"]
    others = {record(["experiment=overfitting", "threads=1", "seed=2"]),
              record(["experiment=overfitting", "threads=1", "seed=1", "algo.lr=0.001"]),
              record(["experiment=overfitting", "seed=1"], {"net": "32,256"})}
    assert first not in others and len(others) == 3
    assert len(list((tmp_path / names.SWEEPS_DIR).glob("*.yaml"))) == 4
