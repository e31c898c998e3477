"""`peglab policies FOLDER DEST`: the trained policies of every cell under FOLDER, weights only, as cell folders
a later evaluation or audit reads without retraining (and small enough to commit beside a report).

For each training cell under FOLDER (done or not: a run still going keeps what it reached), DEST/<cell> gets its
config.yaml and provenance.json, and under checkpoints/ each checkpoint at the cell's evaluation marks (`--marks
eval`, the default) or at every checkpoint mark (`--marks all`), with the actor's weights only (`--critic` keeps
the critic's too): no optimiser, environment or generator state, so it cannot resume training. The checkpoints
keep their names (`ep<episodes>-it<iteration>.pt`) and a `weights_only` flag, so

    peglab evaluate DEST/<cell> --mark 1000          the evaluation protocol on that policy, any size
    peglab audit DEST/<cell> --mark 1000             the stability audit

read them as they read a cell's own. Prints what it wrote and its size; a cell already copied is refreshed.
"""

from __future__ import annotations

import argparse
import io
import shutil
import sys
from pathlib import Path

import yaml

from peglab.algos import spec
from peglab.cells.store import CellFiles, atomic_write, checkpoint_episodes

KEPT = ("version", "counters")  # beside the networks: the checkpoint's format and where training stood


def weights_only(state: dict, critic: bool = False) -> dict:
    """A training checkpoint's state reduced to its policy (and critic) weights."""
    out = {k: state[k] for k in KEPT if k in state}
    out["actor"] = state["actor"]
    if critic:
        out["critic"] = state["critic"]
    out["weights_only"] = True
    return out


def marks_to_keep(raw: dict, which: str) -> list[int]:
    scale = raw["scale"]
    return sorted(set(scale["eval_marks"] if which == "eval" else scale["checkpoint_marks"]))


def copy_cell(root: Path, dest: Path, which: str, critic: bool) -> list[Path]:
    """The weights-only copy of one training cell (nothing for a folder that is not one); the files written."""
    import torch

    files = CellFiles(root)
    raw = yaml.safe_load(files.config.read_text())
    if raw.get("job") != "cell" or not spec(raw["algo"]["name"]).trained:
        return []
    num_envs = int(raw["env"]["num_envs"])
    keep = []
    for mark in marks_to_keep(raw, which):
        try:
            keep.append(files.checkpoint_at(mark, num_envs))
        except ValueError:  # not reached yet (a run still going keeps what it reached)
            continue
    if not keep:
        return []
    out = CellFiles(dest)
    out.checkpoints.mkdir(parents=True, exist_ok=True)
    written = []
    for src in (files.config, files.provenance):
        if src.exists():
            shutil.copyfile(src, dest / src.name)
            written.append(dest / src.name)
    for path in keep:
        buf = io.BytesIO()
        torch.save(weights_only(CellFiles.load_checkpoint(path), critic), buf)
        target = out.checkpoints / path.name
        atomic_write(target, buf.getvalue())
        written.append(target)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="peglab policies", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a sweep folder (outputs/<name>/<scale>) or one cell")
    ap.add_argument("dest", type=Path, help="where the cells' weights-only folders go")
    ap.add_argument("--marks", choices=("eval", "all"), default="eval",
                    help="the checkpoints kept: at scale.eval_marks (default) or at every scale.checkpoint_marks")
    ap.add_argument("--critic", action="store_true", help="keep the critic's weights too")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        print(f"peglab policies: error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    if args.dest.resolve() == args.folder.resolve() or args.folder.resolve() in args.dest.resolve().parents:
        print(f"peglab policies: error: dest {args.dest} must lie outside {args.folder}", file=sys.stderr)
        return 2
    from peglab.cli.sweep import find_cell_folders

    total, cells = 0, 0
    for cell in find_cell_folders(args.folder):
        rel = cell.relative_to(args.folder) if cell != args.folder else Path(cell.name)
        try:
            written = copy_cell(cell, args.dest / rel, args.marks, args.critic)
        except ValueError as exc:  # an unreadable checkpoint: name it, go on with the others
            print(f"peglab policies: error: {exc}", file=sys.stderr)
            continue
        if written:
            cells += 1
            size = sum(p.stat().st_size for p in written)
            total += size
            marks = ", ".join(str(checkpoint_episodes(p)) for p in written if p.suffix == ".pt")
            print(f"{args.dest / rel}: episodes {marks} ({size / 2**20:.1f} MiB)")
    print(f"peglab policies: {cells} cells, {total / 2**20:.1f} MiB in {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
