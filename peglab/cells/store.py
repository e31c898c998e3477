"""A cell's files on disk: atomic writes (peglab.cells.atomic), append-only tidy tables (peglab.cells.csvtable),
provenance, checkpoints and the done marker.

Every file that marks progress is written to a temporary name and renamed, so a crash never leaves a half-written
file that a later run trusts. Tables are appended and flushed row by row, so a partial run still loads; on resume
they are cut back to the checkpoint they resume from. Torch is imported only where checkpoints are read or written.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import fcntl
import functools
import io
import json
import os
import platform
import subprocess
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from peglab import names
from peglab.algos.registry import without_unread
from peglab.cells.atomic import atomic_write, sha256_file  # noqa: F401  (the cell's files' home re-exports them)
from peglab.cells.csvtable import Table
from peglab.envs import task

FIRST_TASK = "peg"  # what a folder without config.yaml's env.name holds (the only task before peglab.envs)

# Keys that may change between a run and its resumption, and that do not belong to a cell's identity.
RUNTIME_KEYS = ("device", "threads", "compile", "speedups", "logger", "progress", "out_dir", "restart",
                "objective", "scale.seeds", "scale.generalization_episode", "scale.arms")
# keys the schema gained after cells were written, each with the value that is the old behaviour: an old
# config.yaml without one reads as holding that value, so the cells it describes still resume and still match.
# (Keys it lost for some algorithms: the learner settings an algorithm does not read, which a PI cell's config.yaml
# held before algorithms had learners, are left out of both sides: `registry.without_unread`.)
ADDED_KEYS: dict[str, Any] = {"algo.constraint.lam_range": [1.0, 1.0], "algo.value_clip_rule": "max"}
PACKAGES = ("peglab", "torch", "torchrl", "tensordict", "hydra-core", "omegaconf", "numpy", "pandas")


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def git_state() -> dict[str, Any]:
    """SHA and dirty flag of the git checkout peglab runs from (None where it is not a checkout)."""
    root = Path(__file__).resolve().parents[2]  # the checkout: peglab/cells/store.py's third parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             check=True, timeout=10).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, check=True, timeout=10).stdout
        return {"git_sha": sha, "git_dirty": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"git_sha": None, "git_dirty": None}


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _drop_keys(config: dict[str, Any], dotted: Sequence[str]) -> dict[str, Any]:
    """A copy of `config` without the given keys (`a.b` removes b inside a)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in config.items()}
    for key in dotted:
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.get(p) if isinstance(node, dict) else None
            if node is None:
                break
        if isinstance(node, dict):
            node.pop(leaf, None)
    return out


def config_diff(old: dict[str, Any], new: dict[str, Any], runtime_keys: Sequence[str] = RUNTIME_KEYS) -> list[str]:
    """The semantic keys in which two cell configs differ (runtime keys ignored; a key of ADDED_KEYS that a config
    lacks reads as its old value; the learner keys a config's algorithm does not read left out): [] means the same
    cell."""
    old, new = without_unread(with_added(old)), without_unread(with_added(new))
    return sorted(_diff_keys(_drop_keys(old, runtime_keys), _drop_keys(new, runtime_keys)))


def with_added(config: dict[str, Any]) -> dict[str, Any]:
    """`config` with each ADDED_KEYS key it lacks set to its old value, where the key's section exists (a learner
    key the config's algorithm does not read is then dropped by `without_unread`, as any other)."""
    out = copy.deepcopy(config)
    for dotted, value in ADDED_KEYS.items():
        *parents, leaf = dotted.split(".")
        node = out
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and leaf not in node:
            node[leaf] = copy.deepcopy(value)
    return out


def _diff_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two nested dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b), key=str):
            out += _diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def checkpoint_episodes(path: Path) -> int:
    """The training episodes a checkpoint file's name holds (`ep000016-it0000032.pt` -> 16)."""
    return int(path.name[2:8])


class CellBusy(RuntimeError):
    """Another live process holds the cell's lock."""


class CellFiles:
    """The folder of one cell and the files in it (names.py documents each)."""

    def __init__(self, root: Path | str, task: str | None = None):
        """`task`: the env.name whose eval.csv columns the folder holds (None: its config.yaml's)."""
        self.root = Path(root)
        self._task = task
        self.config = self.root / names.CONFIG_FILE
        self.provenance = self.root / names.PROVENANCE_FILE
        self.summary = self.root / names.SUMMARY_FILE
        self.done = self.root / names.DONE_FILE
        self.checkpoints = self.root / names.CHECKPOINT_DIR
        self.curve = Table(self.root / names.CURVE_FILE, names.CURVE_COLUMNS)
        self.audit = Table(self.root / names.AUDIT_FILE, names.AUDIT_COLUMNS)

    @functools.cached_property
    def eval(self) -> Table:
        """eval.csv, with its task's columns (names.eval_columns)."""
        name = self._task
        if name is None and self.config.exists():
            name = (self.read_config().get("env") or {}).get("name")
        t = task(name or FIRST_TASK)  # a folder that does not say: the peg, every cell's task before the registry
        return Table(self.root / names.EVAL_FILE, names.eval_columns(t), added=len(names.added_eval_columns(t)))

    def prepare(self, config: dict[str, Any], runtime_keys: Sequence[str] = RUNTIME_KEYS, *,
                restart: bool = False) -> None:
        """Create the folder and write config.yaml, or check that an existing cell ran the same config.

        Keys in `runtime_keys` (device, threads, ...; dotted for nested ones) may differ between a run and its
        resumption (config.yaml then holds the resumption's); any other difference is refused, so one folder never
        mixes two configs. A done cell's config.yaml is left as it is: it says what ran. With `restart`, a
        folder holding another config is moved aside (to `<folder>.replaced-<time>`, nothing is deleted) and the
        cell starts afresh.
        """
        import yaml

        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / ".write-test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise ValueError(f"output folder {self.root} is not writable ({exc.strerror}): "
                             "choose another with out_dir=...") from exc
        if self.config.exists():
            diff = config_diff(self.read_config(), config, runtime_keys)
            if diff and restart:
                with self.lock():  # never move a folder another process is running
                    aside = self.root.with_name(f"{self.root.name}.replaced-{now().replace(':', '')}")
                    self.root.rename(aside)
                self.root.mkdir(parents=True)
            elif diff:
                raise ValueError(
                    f"cell folder {self.root} holds a run with a different config (differs in: {', '.join(diff)}); "
                    "rerun with the same config to resume it, give this run its own folder (name=... or "
                    "out_dir=...), or force a fresh run with restart=true (the old folder is moved aside, not "
                    "deleted)")
            elif self.done.exists():
                return
        atomic_write(self.config, yaml.safe_dump(config, sort_keys=False))

    def read_config(self) -> dict[str, Any]:
        """The config.yaml the cell ran (ValueError, naming the file, if it is not valid YAML)."""
        import yaml

        try:
            return yaml.safe_load(self.config.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"{self.config} is not valid YAML ({exc}); delete the cell folder to start over") \
                from exc

    def read_summary(self) -> dict[str, Any]:
        return json.loads(self.summary.read_text())

    # ---------------------------------------------------------------------------------------------- provenance
    def read_provenance(self) -> dict[str, Any]:
        return json.loads(self.provenance.read_text()) if self.provenance.exists() else {}

    def write_provenance(self, **fields: Any) -> dict[str, Any]:
        prov = self.read_provenance()
        prov.update(fields)
        atomic_write(self.provenance, json.dumps(prov, indent=2, default=str) + "\n")
        return prov

    def start(self, device: str, **run: Any) -> None:
        """Mark the cell running; `run` adds fields to this run's entry in `runs` (e.g. its torch threads)."""
        prov = self.read_provenance()
        runs = prov.get("runs", []) + [{"start": now(), "host": platform.node(), **run}]
        self.write_provenance(**git_state(), packages=package_versions(), python=platform.python_version(),
                              device=device, start_time=prov.get("start_time", now()), end_time=None,
                              status=names.RUNNING, error=None, runs=runs)

    def finish(self, status: str, error: str | None = None) -> None:
        self.write_provenance(status=status, end_time=now(), error=error)

    def status(self) -> tuple[str, str]:
        """(status, detail) from the folder alone: done (DONE marker), running (another live process holds the
        lock), failed, interrupted (stopped, or killed: its lock is free), pending (never started); detail: the
        holder, or the last line of the recorded error. Reads only."""
        if self.done.exists():
            return names.DONE, ""
        try:
            prov = self.read_provenance()
        except (OSError, ValueError):
            prov = {}
        holder = self.lock_holder()
        if holder is not None:
            return names.RUNNING, holder
        error = (prov.get(names.PROVENANCE_ERROR) or "").strip().splitlines()
        detail = error[-1] if error else ""
        if prov.get("status") == names.FAILED:
            return names.FAILED, detail
        if prov.get("status") in (names.RUNNING, names.INTERRUPTED):  # "running" with a free lock: it died
            return names.INTERRUPTED, detail or "killed: rerun to resume from its checkpoint"
        return names.PENDING, ""

    def tables(self) -> tuple[Table, ...]:
        return (self.curve, self.eval, self.audit)

    def checksums(self) -> dict[str, str]:
        """sha256 of each metrics table, as recorded when the cell is done and verified by the aggregator."""
        return {t.path.name: c for t in self.tables() if (c := t.checksum()) is not None}

    def write_summary(self, summary: dict[str, Any]) -> None:
        atomic_write(self.summary, json.dumps(summary, indent=2) + "\n")

    def mark_done(self, summary: dict[str, Any]) -> None:
        self.write_summary(summary)
        self.write_provenance(checksums=self.checksums())
        self.finish(names.DONE)
        atomic_write(self.done, now() + "\n")

    @contextlib.contextmanager
    def lock(self):
        """Hold the cell's lock (an flock on `.lock`) or raise CellBusy naming the holder.

        The kernel drops an flock when its process dies, so a lock left by a killed run is simply taken over.
        (flock is per machine: on a shared filesystem, give concurrent machines different cells.)
        """
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / names.LOCK_FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
                raise CellBusy(f"cell {self.root} is being run by another process ({holder}); skipped") from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} on {platform.node()} since {now()}\n".encode(), 0)
            yield
        finally:
            os.close(fd)  # closing releases the flock

    def lock_holder(self) -> str | None:
        """Who holds the cell's lock now ("pid ... on ... since ..."), or None; reads only, takes nothing."""
        path = self.root / names.LOCK_FILE
        if not path.exists():
            return None
        fd = os.open(path, os.O_RDONLY)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # a shared lock is refused while a run holds it
            except BlockingIOError:
                return os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            return None
        finally:
            os.close(fd)

    def clear_tables(self) -> None:
        """Delete the metrics tables (a fresh start writes them anew)."""
        for table in self.tables():
            table.path.unlink(missing_ok=True)

    # ---------------------------------------------------------------------------------------- checkpoints
    def checkpoint_files(self) -> list[tuple[int, Path]]:
        """(training episodes, path) of every checkpoint on disk, in order of progress (`checkpoint_path`'s names)."""
        found = sorted(self.checkpoints.glob("ep*-it*.pt")) if self.checkpoints.is_dir() else []
        return [(checkpoint_episodes(p), p) for p in found]

    def checkpoint_at(self, episodes: int, num_envs: int) -> Path:
        """The checkpoint written when training first reached `episodes` (within one round of `num_envs`)."""
        found = self.checkpoint_files()
        for ep, path in found:
            if episodes <= ep < episodes + num_envs:
                return path
        have = ", ".join(p.name for _, p in found) or "none"
        raise ValueError(f"cell {self.root} has no checkpoint at episode {episodes} (has: {have}); train it first "
                         f"(experiment=stability) with {episodes} in scale.checkpoint_marks")

    def checkpoint_path(self, episodes: int, iteration: int) -> Path:
        return self.checkpoints / f"ep{episodes:06d}-it{iteration:07d}.pt"  # sorts by progress

    def latest_checkpoint(self) -> Path | None:
        found = sorted(self.checkpoints.glob("ep*.pt")) if self.checkpoints.exists() else []
        return found[-1] if found else None

    def save_checkpoint(self, episodes: int, iteration: int, state: dict[str, Any]) -> Path:

        import torch

        buf = io.BytesIO()
        torch.save(state, buf)
        path = self.checkpoint_path(episodes, iteration)
        atomic_write(path, buf.getvalue())
        return path

    @staticmethod
    def load_checkpoint(path: Path) -> dict[str, Any]:
        import torch

        try:
            return torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a truncated or foreign file: say which one
            raise ValueError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {exc}); "
                             "delete it to resume from the previous checkpoint") from exc
