"""Experiment presets and sweeps through the real command line: expansion, resume, failure isolation, launchers."""

from __future__ import annotations

import glob
import json
import os
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from hydra import compose as hydra_compose
from hydra import initialize_config_dir

from peglab import names
from peglab.cli import CONF_DIR, cell_dir, compose, one_line, quote_numeric_choices
from peglab.cli.sweep import expand
from peglab.runtime.threads import usable_cores

ROOT = Path(__file__).resolve().parents[1]
# 256-step training episodes, a 512-step test horizon: a cell takes a few seconds
FAST = ["env.train_horizon=256", "env.test_horizon=512", "scale.eval_trajectories=16", "audit.samples=500",
        "progress=none"]


def cell(*overrides: str) -> str:
    """The folder name (peglab.cells.identity) of the cell these overrides give (`-m` dropped)."""
    last = {o.split("=", 1)[0]: o for o in overrides if o != "-m" and not o.startswith("hydra")}  # the last wins
    return cell_dir(list(last.values())).name


def jobs(*overrides: str) -> list[list[str]]:
    """The cells a sweep with these command-line overrides launches (the basic sweeper's own expansion)."""
    args = quote_numeric_choices(list(overrides))
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        plain = [a for a in args if "," not in a]  # compose refuses sweeps; the preset's own params come from here
        cfg = hydra_compose(config_name="config", overrides=plain, return_hydra_config=True)
        params = {k: str(v) for k, v in cfg.hydra.sweeper.params.items()}
    return expand(args, params)


@pytest.mark.parametrize("experiment,scale,groups,seeds", [
    ("terminal_constraint", "paper", 2 * 3, 5), ("stability", "paper", 2, 5), ("generalization", "paper", 2, 5),
    ("overfitting", "paper", 2 * 6, 5), ("overfitting", "quick", 2 * 6, 3), ("terminal_constraint", "tiny", 6, 2),
])
def test_presets_launch_one_job_per_algo_and_net_training_every_seed(experiment, scale, groups, seeds):
    batch = jobs(f"experiment={experiment}", f"scale={scale}")
    assert len(batch) == groups
    assert len({tuple(j) for j in batch}) == groups  # no job twice
    assert not any(o.startswith("seed=") for j in batch for o in j)  # the seeds are the job's group
    cfg = compose([f"experiment={experiment}", f"scale={scale}", *batch[0]])
    assert cfg.seed == cfg.scale.seeds and len(cfg.seed) == seeds


def test_cli_sweeps_narrow_a_preset():
    batch = jobs("experiment=overfitting", "scale=paper", "net=32,256,512")
    assert len(batch) == 2 * 3  # 6 jobs, each a group of the scale's 5 seeds
    assert {o for j in batch for o in j if o.startswith("net=")} == {"net='32'", "net='256'", "net='512'"}
    assert len(jobs("experiment=overfitting", "scale=paper", "seed=3", "algo=cppo")) == 6
    assert len(jobs("experiment=overfitting", "net=512c32")) == 2  # a non-numeric option passes through
    per_seed = jobs("experiment=stability", "scale=paper", "seed=0,1")  # one process per seed: the slower way
    assert len(per_seed) == 2 * 2 and {o for j in per_seed for o in j if o.startswith("seed=")} == {"seed=0", "seed=1"}


def test_cell_folders_follow_names_cell_name():
    """Hydra's sweep subdir (conf/config.yaml) and the generalize job's lookup name the same folder."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=["algo=cppo", "net=512c32", "seed=4"],
                            return_hydra_config=True)
        assert cfg.hydra.sweep.subdir == names.cell_name("cppo", 512, 32, 4) == "cppo-net512c32-seed4"
        gen = hydra_compose(config_name="config", overrides=["experiment=generalization", "seed=4"],
                            return_hydra_config=True)
        assert gen.hydra.sweep.subdir == f"{names.GENERALIZATION_DIR}/{names.cell_name('ppo_tc', 32, 32, 4)}"


def test_missing_launcher_plugin_says_how_to_install():
    from hydra.errors import MissingConfigException

    exc = MissingConfigException("Could not find 'hydra/launcher/joblib'", "hydra/launcher/joblib",
                                 options=["basic"])
    assert "pip install -e '.[launchers]'" in one_line(exc)


def peglab(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peglab", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, **kw)


def status(sweep: Path) -> dict[str, str]:
    """{cell folder: status} of the table(s) `python -m peglab.status` prints for the sweep(s) at or below `sweep`."""
    from peglab.cli.sweep import STATUS_ORDER

    res = subprocess.run([sys.executable, "-m", "peglab.status", str(sweep)], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    rows = [ln.split() for ln in res.stdout.splitlines()]
    return {r[0]: r[1] for r in rows if len(r) > 1 and r[1] in STATUS_ORDER}


def runs(cell: Path) -> int:
    return len(json.loads((cell / names.PROVENANCE_FILE).read_text())["runs"])


def kill_at_checkpoint(args: list[str], cell_dir: Path, pattern: str) -> None:
    """Run `peglab args` and SIGKILL it (its whole process group) once `cell_dir` holds a checkpoint `pattern`."""
    proc = subprocess.Popen([sys.executable, "-m", "peglab", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    while not list((cell_dir / names.CHECKPOINT_DIR).glob(pattern)):
        assert proc.poll() is None and time.monotonic() < deadline, f"the run ended before {cell_dir} held {pattern}"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.slow  # a long end-to-end run: `make test-slow` (CI runs both)
def test_killed_sweep_resumes_and_skips_finished_cells_then_aggregates(tmp_path):
    args = ["experiment=stability", "-m", *FAST, f"out_dir={tmp_path}", "scale.episodes=64",
            "scale.checkpoint_marks=[16,32,48,64]", "scale.eval_marks=[32,64]", "scale.generalization_episode=32"]
    sweep = tmp_path / "paper" / "tiny"
    order = [cell(*args, f"algo={a}", f"seed={s}") for a in ("ppo_tc", "cppo") for s in (0, 1)]
    # FAST etc.: seven overrides, the first four by key readable, then a hash of all seven (peglab.cells.identity)
    assert order[0].startswith("ppo_tc-net32c32-seed0-audit.samples=500,env.test_horizon=512,env.train_horizon=256,"
                               "scale.checkpoint_marks=[16,32,48,64],cfg") and len(set(order)) == 4
    victim = sweep / order[2]
    kill_at_checkpoint(args, victim, "ep000016-*.pt")
    assert not (victim / names.DONE_FILE).exists()
    # cppo's seeds 0 and 1 train as one group (the preset's job): both were interrupted
    assert status(sweep) == {order[0]: "done", order[1]: "done", order[2]: "interrupted", order[3]: "interrupted"}
    done_mtimes = {c: (sweep / c / names.DONE_FILE).stat().st_mtime_ns for c in order[:2]}

    res = peglab(args)
    assert res.returncode == 0, res.stderr
    assert "4 cells: 4 done" in res.stderr
    assert {c: (sweep / c / names.DONE_FILE).stat().st_mtime_ns for c in order[:2]} == done_mtimes
    assert [runs(sweep / c) for c in order] == [1, 1, 2, 2]  # only the killed group ran again, resumed
    assert status(sweep) == dict.fromkeys(order, "done")

    gen = peglab(["experiment=generalization", "-m", *args[2:]])
    assert gen.returncode == 0, gen.stderr
    prov = json.loads((sweep / names.GENERALIZATION_DIR / order[2] / names.PROVENANCE_FILE).read_text())
    assert Path(prov["source_checkpoint"]).name.startswith("ep000032-")  # the checkpoint, not retrained
    agg = subprocess.run([sys.executable, "-m", "peglab.aggregate", str(sweep)], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert agg.returncode == 0, agg.stderr
    report = sweep / "report"
    for stem in ("terminal_constraint", "stability", "generalization", "overfitting"):
        for ext in ("png", "pdf", "csv"):
            assert (report / f"{stem}.{ext}").stat().st_size > 0
    text = (report / "report.md").read_text()
    n_claims = len((report / "claims.csv").read_text().strip().splitlines()) - 1
    section = text.split("## Claims")[1].split("\n## ")[0]
    assert sum(1 for ln in section.splitlines() if ln.startswith("| ") and ln.count("|") == 8) - 1 == n_claims >= 20
    assert "`stability`: 4 of 4 cells done" in text and "`generalization`: 4 of 4 cells done" in text


INJECT = """
import sys
import peglab.jobs.group as jobs
real = jobs.train_group
def failing(cfgs, *args, **kwargs):
    if cfgs[0].seed == 1:
        raise RuntimeError("injected failure in seed 1")
    return real(cfgs, *args, **kwargs)
jobs.train_group = failing
from peglab.cli import main
sys.argv = ["peglab", *sys.argv[1:]]
main()
"""


def test_a_failing_cell_does_not_stop_the_sweep(tmp_path):
    args = ["experiment=terminal_constraint", "-m", "algo=ppo_tc", "net=16", "seed=0,1,2", "scale.episodes=16",
            "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]", *FAST, f"out_dir={tmp_path}"]
    res = subprocess.run([sys.executable, "-c", INJECT, *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    sweep = tmp_path / "paper" / "tiny"
    assert res.returncode == 1
    assert "peglab: cell failed:" in res.stderr and "the sweep goes on" in res.stderr
    assert "3 cells: 2 done, 1 failed" in res.stderr
    folders = {s: cell(*args, f"seed={s}") for s in (0, 1, 2)}
    for seed in (0, 2):
        assert (sweep / folders[seed] / names.DONE_FILE).exists()
    prov = json.loads((sweep / folders[1] / names.PROVENANCE_FILE).read_text())
    assert prov["status"] == names.FAILED and "injected failure in seed 1" in prov["error"]
    assert status(sweep)[folders[1]] == "failed"
    agg = subprocess.run([sys.executable, "-m", "peglab.aggregate", str(sweep)], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert agg.returncode == 1  # unfinished work is not a clean exit
    assert (sweep / "report" / "terminal_constraint.png").exists()
    assert "ppo_tc 3x16 seed 1 (failed)" in (sweep / "report" / "report.md").read_text()


def test_changed_config_is_refused_then_restart_moves_it_aside(tmp_path):
    base = ["algo=ppo_tc", "net=16", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
            *FAST, f"out_dir={tmp_path}"]
    assert peglab(base).returncode == 0
    cell = cell_dir(base)
    run = json.loads((cell / names.PROVENANCE_FILE).read_text())["runs"][0]  # threads=auto, a single run
    assert run["threads"] == "auto" and run["parallel_cells"] == 1
    # net=16: one thread for training and the audit, and for its rollouts of 16 trajectories (< 1000)
    assert run["torch_threads"] == {"train": 1, "evaluate": 1, "rollout": 1}
    # A folder that holds another config (one written before cells had identities, say) is refused, or moved
    # aside with restart=true. Today another config gets its own folder, so fake the old layout by hand.
    changed_cfg = yaml.safe_load((cell / names.CONFIG_FILE).read_text())
    changed_cfg["env"]["K_sur_range"] = [1.0, 20.0]
    (cell / names.CONFIG_FILE).write_text(yaml.safe_dump(changed_cfg, sort_keys=False))
    changed = peglab(base)
    assert changed.returncode == 2
    assert "differs in: env.K_sur_range" in changed.stderr and "restart=true" in changed.stderr
    again = peglab([*base, "restart=true"])
    assert again.returncode == 0, again.stderr
    aside = list(cell.parent.glob(f"{glob.escape(cell.name)}.replaced-*"))  # the name holds [16]: escaped
    assert len(aside) == 1 and (aside[0] / names.DONE_FILE).exists()  # the old run kept, whole
    assert yaml.safe_load((cell / names.CONFIG_FILE).read_text())["env"]["K_sur_range"] == [1.0, 31.0]


def test_a_plain_sweep_of_a_hyperparameter_gives_one_cell_per_value_and_records_a_bad_one(tmp_path):
    """The README's plain sweep (no preset) over a hyperparameter, with one refused value: distinct cells, the
    sweep recorded, exit 1, and the aggregator reports the two good values as two arms."""
    args = ["-m", "net=16", "algo.lr=1e-4,3e-4,-1", "scale.episodes=16", "scale.checkpoint_marks=[16]",
            "scale.eval_marks=[16]", *FAST, f"out_dir={tmp_path}"]
    res = peglab(args)
    assert res.returncode == 1, res.stderr[-3000:]
    sweep = tmp_path / "default" / "tiny"
    assert len(list((sweep / "sweeps").glob("sweep-*.yaml"))) == 1
    assert "3 cells: 2 done, 1 invalid" in res.stderr
    assert "'algo.lr' = -1.0 is invalid: must lie in (0, 1]" in res.stderr
    assert "Warning" not in res.stderr
    lows, high = cell(*args, "algo.lr=1e-4"), cell(*args, "algo.lr=3e-4")
    assert lows != high and {p.parent.name for p in sweep.glob("*/DONE")} == {lows, high}
    prov = json.loads((sweep / high / names.PROVENANCE_FILE).read_text())
    assert prov["identity"]["algo.lr"] == 0.0003 and "algo.lr" not in \
        json.loads((sweep / lows / names.PROVENANCE_FILE).read_text())["identity"]
    agg = subprocess.run([sys.executable, "-m", "peglab.aggregate", str(sweep)], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert agg.returncode == 0, agg.stderr
    cells = pd.read_csv(sweep / names.CELLS_FILE, keep_default_na=False).set_index("cell")
    assert "algo.lr=0.0003" in cells.loc[str(sweep / high), "overrides"]
    assert "algo.lr" not in cells.loc[str(sweep / lows), "overrides"]
    assert "env.train_horizon=256" in cells.loc[str(sweep / lows), "overrides"]  # FAST: shared by both cells
    arms = pd.read_csv(sweep / "report" / "arms.csv")  # not a preset's sweep: its arms compared, no paper claims
    assert list(arms["arm"]) == ["ppo_tc 3x16 algo.lr=0.0001 (default)", "ppo_tc 3x16 algo.lr=0.0003"]


def test_submitit_local_runs_a_two_cell_sweep(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    args = ["experiment=terminal_constraint", "-m", "algo=ppo_tc", "net=16", "hydra/launcher=submitit_local",
            "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]", *FAST, f"out_dir={tmp_path}"]
    res = peglab(args)
    assert res.returncode == 0, res.stderr[-3000:]
    sweep = tmp_path / "paper" / "tiny"
    for seed in (0, 1):
        assert (sweep / cell(*args, f"seed={seed}") / names.DONE_FILE).exists()
    assert (sweep / ".submitit").is_dir()  # the jobs really went through submitit
    assert "2 cells: 2 done" in res.stderr
    run = json.loads((sweep / cell(*args, "seed=0") / names.PROVENANCE_FILE).read_text())["runs"][0]
    assert run["parallel_cells"] == usable_cores()  # submitit_local may run every cell at once: one thread each
    assert run["torch_threads"] == {"train": 1, "evaluate": 1, "rollout": 1}


def test_joblib_cells_share_the_cores(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    args = ["experiment=terminal_constraint", "-m", "algo=ppo_tc", "net=128", "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
            *FAST, f"out_dir={tmp_path}"]
    res = peglab(args)
    assert res.returncode == 0, res.stderr[-3000:]
    share = max(1, usable_cores() // 2)
    for seed in (0, 1):
        folder = tmp_path / "paper" / "tiny" / cell(*args, f"seed={seed}")
        run = json.loads((folder / names.PROVENANCE_FILE).read_text())["runs"][0]
        assert run["parallel_cells"] == 2  # hydra.launcher.n_jobs
        # net=128: the share for training and the audit; its rollouts of 16 trajectories (< 1000) one thread
        assert run["torch_threads"] == {"train": share, "evaluate": share, "rollout": 1}


def test_a_folder_from_before_identities_is_read_as_the_cell(tmp_path):
    """Folders were once named <algo>-net<a>c<c>-seed<s> whatever their overrides: one that holds this very config
    is the cell (rerun: skipped as done, no second folder); one holding another config is not."""
    base = ["algo=ppo_tc", "net=16", "scale.episodes=16", "scale.checkpoint_marks=[16]", "scale.eval_marks=[16]",
            *FAST, f"out_dir={tmp_path}"]
    assert peglab(base).returncode == 0
    new = cell_dir(base)
    legacy = new.with_name("ppo_tc-net16c16-seed0")
    assert new != legacy
    new.rename(legacy)
    assert cell_dir(base) == legacy
    again = peglab(base)
    assert again.returncode == 0 and "is done already" in again.stderr
    assert sorted(p.name for p in legacy.parent.iterdir()) == [legacy.name]
    assert cell_dir([*base, "algo.lr=0.0002"]) != legacy  # another config: its own identity folder


@pytest.mark.slow  # a long end-to-end run: `make test-slow` (CI runs both)
def test_a_killed_cell_packed_unpacked_elsewhere_resumes_to_the_uninterrupted_tables(tmp_path):
    """`make pack` / `make unpack` carry a cell's resumable state to another folder (another machine): resumed
    there it writes exactly the tables of the same cell run without a stop."""
    args = ["algo=ppo_tc", "seed=0", *FAST, "scale.episodes=64", "scale.checkpoint_marks=[16,32,48,64]",
            "scale.eval_marks=[32,64]"]
    whole, first, second = tmp_path / "whole", tmp_path / "first", tmp_path / "second"
    assert peglab([*args, f"out_dir={whole}"]).returncode == 0
    name = cell(*args)
    victim = first / "default" / "tiny" / name
    kill_at_checkpoint([*args, f"out_dir={first}"], victim, "ep000032-*.pt")
    archive = tmp_path / "run.tar.xz"
    make = lambda *a: subprocess.run(["make", "--no-print-directory", *a], cwd=ROOT, capture_output=True,  # noqa: E731
                                     text=True, timeout=300)
    packed = make("pack", f"DIR={first / 'default' / 'tiny'}", f"TO={archive}", "LATEST=1")
    assert packed.returncode == 0, packed.stderr
    listed = lambda a: [m for m in tarfile.open(a).getnames() if m.endswith(".pt")]  # noqa: E731
    latest = sorted((victim / names.CHECKPOINT_DIR).glob("*.pt"))[-1]  # zero-padded: the name order is progress
    assert [Path(m).name for m in listed(archive)] == [latest.name]
    whole_state = tmp_path / "all.tar.xz"
    assert make("pack", f"DIR={first / 'default' / 'tiny'}", f"TO={whole_state}").returncode == 0
    assert len(listed(whole_state)) == len(list((victim / names.CHECKPOINT_DIR).glob("*.pt"))) >= 2
    unpacked = make("unpack", f"FROM={archive}", f"DIR={second / 'default'}")
    assert unpacked.returncode == 0, unpacked.stderr
    moved = second / "default" / "tiny" / name
    assert not (moved / names.LOCK_FILE).exists() and not (moved / names.DONE_FILE).exists()
    assert peglab([*args, f"out_dir={second}"]).returncode == 0
    assert runs(moved) == 2  # resumed, not retrained
    for table in (names.CURVE_FILE, names.EVAL_FILE, names.AUDIT_FILE):
        assert (moved / table).read_bytes() == (whole / "default" / "tiny" / name / table).read_bytes(), table
    assert make("pack", "DIR=", "TO=").returncode == 2  # a missing argument says what to give


def test_pack_live_leaves_out_the_checkpoints_of_done_cells_only(tmp_path):
    """LIVE=1: a done cell is not rerun, so its checkpoints stay out of the archive (its tables and DONE marker go
    in); a cell still under way keeps them (with LATEST=1, its latest only)."""
    sweep = tmp_path / "sweep"
    for cell_name, done in (("a", True), ("b", False), ("b-DONE-not", False)):
        (sweep / cell_name / names.CHECKPOINT_DIR).mkdir(parents=True)
        for f in (names.CURVE_FILE, *(f"{names.CHECKPOINT_DIR}/ep0000{e}-it00000{e}.pt" for e in (16, 32))):
            (sweep / cell_name / f).write_text("x")
        if done:
            (sweep / cell_name / names.DONE_FILE).write_text("")

    def members(*flags):
        archive = tmp_path / f"{'-'.join(flags)}.tar.xz"
        res = subprocess.run(["make", "--no-print-directory", "pack", f"DIR={sweep}", f"TO={archive}", *flags],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        return sorted(tarfile.open(archive).getnames())

    a, b, c = "sweep/a", "sweep/b", "sweep/b-DONE-not"
    ck = lambda cell_name, e: f"{cell_name}/{names.CHECKPOINT_DIR}/ep0000{e}-it00000{e}.pt"  # noqa: E731
    tables = [f"{a}/{names.CURVE_FILE}", f"{a}/{names.DONE_FILE}", f"{b}/{names.CURVE_FILE}",
              f"{c}/{names.CURVE_FILE}"]
    assert members("LIVE=1") == sorted([*tables, ck(b, 16), ck(b, 32), ck(c, 16), ck(c, 32)])
    assert members("LIVE=1", "LATEST=1") == sorted([*tables, ck(b, 32), ck(c, 32)])
    assert members() == sorted([*tables, *(ck(x, e) for x in (a, b, c) for e in (16, 32))])


@pytest.mark.slow  # a long end-to-end run: `make test-slow` (CI runs both)
def test_a_stopped_joblib_sweep_loses_no_cell_and_starts_no_other(tmp_path):
    """SIGTERM to a joblib multirun's parent: it passes the stop to its workers and waits; each running cell
    writes its checkpoint and returns (an exiting worker made joblib kill its siblings mid-checkpoint), no
    further cell starts, the parent exits 143; rerunning resumes every cell from its own checkpoint."""
    args = ["-m", "algo=ppo_tc", "seed=0,1,2", *FAST, f"out_dir={tmp_path}", "name=stop", "scale.episodes=96",
            "scale.checkpoint_marks=[16,96]", "scale.eval_marks=[96]", "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2", "threads=1"]
    sweep = tmp_path / "stop" / "tiny"
    order = [cell(*args, f"seed={s}") for s in (0, 1, 2)]
    proc = subprocess.Popen([sys.executable, "-m", "peglab", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    deadline = time.monotonic() + 300
    while sum(bool(list((sweep / c / names.CHECKPOINT_DIR).glob("ep000016-*.pt"))) for c in order) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended before two cells checkpointed"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # the parent only (its own session): it must pass the stop on
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, out[-3000:]
    states = status(sweep)
    started = [c for c in order if (sweep / c / names.CONFIG_FILE).exists()]
    assert len(started) == 2, states  # the third cell never started
    latest = {}
    for c in started:
        assert states[c] == "interrupted", (c, states)
        assert "interrupted by SIGTERM" in (sweep / c / "peglab.log").read_text()  # its own stop, checkpointed
        latest[c] = sorted((sweep / c / names.CHECKPOINT_DIR).glob("*.pt"))[-1].name
    res = peglab(args)
    assert res.returncode == 0, res.stderr[-3000:]
    assert status(sweep) == dict.fromkeys(order, "done")
    for c in started:  # each resumed from the checkpoint its stop wrote
        assert f"resuming from {latest[c]}" in (sweep / c / "peglab.log").read_text()
