"""`make bench-learning`: does peglab's PPO learn? ppo_tc and cppo 3x32 over several seeds, judged on the
deterministic policy, beside an independent implementation of the same PPO.

    python -m benchmarks.learning [--seeds 0,1,2] [--episodes 800] [--marks 400,800] [--jobs 2] [--impls reference,sb3]

1. peglab: one sweep through the real CLI (`python -m peglab -m algo=ppo_tc,cppo seed=...`, the joblib launcher
   with `--jobs` cells at once), scale=quick's evaluation (256 test trajectories of 8000 steps) at each mark.
   The cells live in `<out>/<name>/quick/`, so an interrupted benchmark resumes where it stopped.
2. other implementations of ppo_tc (`--impls`), trained with the same seeds and settings and evaluated by the same
   protocol on the same test trajectories: `reference`, `benchmarks/reference_ppo.py` (pure torch, written to
   match peglab: same seed, same random stream, so it checks TorchRL's pieces rather than giving another sample),
   and `sb3`, Stable-Baselines3 PPO (`benchmarks/sb3_ppo.py`: its own code, init and random streams, so an
   independent run); results in `<out>/<name>/<impl>-seed<seed>.json` (a finished one is not rerun), with the
   whole training curve. `sb3` saves its state (model, optimiser, envs, random streams) about every
   `--resume-every` episodes to `<impl>-seed<seed>.json.state` and, rerun, goes on from there exactly as if it
   had not stopped (`benchmarks/others.py`); `--algos ''` trains the others alone (e.g. SB3 at 3x256 for 3000
   episodes beside an existing sweep's cells: `--algos '' --impls sb3 --episodes 3000 --marks 1000,2000,3000
   net=256 scale.eval_trajectories=1000` trains and evaluates what `scale=workstation`'s ppo_tc 3x256 cells did).
3. a table per (implementation, algorithm, seed, mark): the training return (mean of the last `num_envs`
   episodes before the mark, stochastic policy), the deterministic return (first 4000 steps of the test
   trajectories), the fractions with final error > 0.4 and > 0.2, the mean final |e_x| and |e_f|, the action std,
   the fractions of trajectories ending with the peg pinned at the position box's lower edge (`x at edge`: the
   command sits below the clip box) or off the surface (`no contact`), and the failure classes of those above
   0.4; then the mean over seeds with its min-max; then each run's training curve judged by the report's
   collapse rule (peglab.aggregate.curve_rules). Written to `<out>/<name>/learning.md` and `.csv`.
   `--cells CELL ...` tabulates finished cell folders of any sweep the same way instead of training (each
   labelled by its identity overrides beyond the budget: `peglab algo.value_clip_rule=clipped`).

A benchmark, not a test, and resumable (hours on a 2-core machine: docs/performance.md); `--impls sb3` leaves the
reference out.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import pandas as pd

from benchmarks import others
from peglab import names
from peglab.cli import cell_dir

ROOT = Path(__file__).resolve().parent.parent
COLUMNS = ("impl", "algo", "seed", "mark", "train_return", "det_return", "frac_gt_0.4", "frac_gt_0.2",
           "final_e_x", "final_e_f", "action_std", "x_at_edge", "no_contact", "failures_gt_0_4")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.learning", description=__doc__.split("\n\n")[0])
    p.add_argument("--algos", default="ppo_tc,cppo",
                   help="peglab's algorithms (default ppo_tc,cppo); '' for none: only the other implementations")
    p.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    p.add_argument("--episodes", type=int, default=800, help="training episodes per cell (default 800)")
    p.add_argument("--marks", default="400,800", help="evaluation marks in episodes (default 400,800)")
    p.add_argument("--jobs", type=int, default=2, help="cells (and reference runs) at once (default 2)")
    p.add_argument("--impls", default="reference,sb3",
                   help="other implementations of ppo_tc to train and evaluate beside peglab: reference "
                        "(benchmarks/reference_ppo.py), sb3 (needs the bench extra); '' for none (default both)")
    p.add_argument("--resume-every", type=int, default=250,
                   help="episodes between the saved states of an implementation that can stop and go on (sb3), "
                        "each rounded to an episode boundary that is also a batch's (default 250)")
    p.add_argument("--out", type=Path, default=ROOT / "outputs", help="out_dir of the cells (default outputs/)")
    p.add_argument("--name", default="bench-learning", help="folder under --out (default bench-learning)")
    p.add_argument("--cells", type=Path, nargs="*", default=[],
                   help="tabulate these finished cell folders (any sweep, at the --marks they evaluated, each "
                        "labelled by its identity overrides beyond the budget) instead of training")
    p.add_argument("overrides", nargs="*", help="extra peglab overrides for every implementation, e.g. "
                   "net.init=torch_default; give such a variant its own --name (a cell folder holding another config "
                   "is refused)")
    args = p.parse_args(argv)
    args.seeds = [int(s) for s in args.seeds.split(",")]
    args.marks = [int(m) for m in args.marks.split(",")]
    args.algos = [a for a in args.algos.split(",") if a]
    args.impls = [i for i in args.impls.split(",") if i]
    unknown = sorted(set(args.impls) - set(others.IMPLS))
    if unknown:
        p.error(f"--impls: unknown {', '.join(unknown)}; allowed: {', '.join(others.IMPLS)}")
    return args


def cell_overrides(args) -> list[str]:
    """The budget: scale=quick's evaluation at --marks, checkpoints every 200 episodes (resume points)."""
    ckpts = sorted({*range(200, args.episodes, 200), *args.marks, args.episodes})
    marks = ",".join(map(str, args.marks))
    return ["scale=quick", f"scale.episodes={args.episodes}", f"scale.checkpoint_marks=[{','.join(map(str, ckpts))}]",
            f"scale.eval_marks=[{marks}]", f"name={args.name}", f"out_dir={args.out}", "progress=log",
            *args.overrides]


def run_peglab(args) -> int:
    launcher = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.jobs}"] if args.jobs > 1 else []
    cmd = [sys.executable, "-m", "peglab", "-m", f"algo={','.join(args.algos)}",
           f"seed={','.join(map(str, args.seeds))}", *cell_overrides(args), *launcher]
    print("$", " ".join(cmd), flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode


PINNED_TOL = 1e-3  # |final error - the error of a pinned state| below this: the state sits there


def eval_row(impl: str, algo: str, seed: int, mark: int, ev: pd.DataFrame, train_returns: list[float],
             action_std: float, x_lo: float) -> dict:
    """One table row from a mark's eval.csv rows (training distribution) and the training returns before it.

    Two failure modes read off the files: `x_at_edge`, the fraction of trajectories that end with the peg at the
    lower edge of the position box (|e_x| = x_d - x_lo: the position command sits below the clip box, where the
    x channel gets no gradient), and `no_contact`, those that end off the surface (|e_f| = |f_d|: f = 0)."""
    err = ev[names.FINAL_ERROR]
    failing = ev[err > 0.4]
    classes = failing[names.FAILURE_CLASS].value_counts().to_dict() if len(failing) else {}
    x_at_edge = ((ev[names.FINAL_E_X] - (ev["x_d"] - x_lo)).abs() < PINNED_TOL).mean()
    no_contact = ((ev[names.FINAL_E_F] - ev["f_d"].abs()).abs() < PINNED_TOL).mean()
    return dict(impl=impl, algo=algo, seed=seed, mark=mark,
                train_return=sum(train_returns) / len(train_returns) if train_returns else math.nan,
                det_return=float(ev[names.RETURN_TRAIN_HORIZON].mean()),
                **{"frac_gt_0.4": float((err > 0.4).mean()), "frac_gt_0.2": float((err > 0.2).mean())},
                final_e_x=float(ev[names.FINAL_E_X].mean()), final_e_f=float(ev[names.FINAL_E_F].mean()),
                action_std=action_std, x_at_edge=float(x_at_edge), no_contact=float(no_contact),
                failures_gt_0_4=" ".join(f"{k} {v}" for k, v in sorted(classes.items())) or "-")


def cell_rows(curve: pd.DataFrame, evals: pd.DataFrame, impl: str, algo: str, seed: int, marks: list[int],
              num_envs: int, x_lo: float) -> list[dict]:
    """A finished cell's table rows at `marks` from its curve.csv and eval.csv (the training distribution's rows;
    the returns and action std up to the batch that reached each mark)."""
    returns = curve[curve.metric == names.TRAIN_RETURN]
    stds = curve[curve.metric == names.ACTION_STD]
    rows = []
    for mark in marks:
        before = returns[returns.episodes <= mark].value.tolist()[-num_envs:]
        at = returns[returns.episodes >= mark].iteration.min()  # the iteration that reached the mark
        std = stds[stds.iteration <= at].value.tolist()
        ev = evals[(evals[names.EVAL_MARK] == mark) & (evals[names.DISTRIBUTION] == "train")]
        rows.append(eval_row(impl, algo, seed, mark, ev, before, std[-1] if std else math.nan, x_lo))
    return rows


def peglab_rows(args, num_envs: int, x_lo: float) -> list[dict]:
    rows = []
    for algo in args.algos:
        for seed in args.seeds:
            cell = cell_dir([*cell_overrides(args), f"algo={algo}", f"seed={seed}"])  # the cell's identity
            if not (cell / names.DONE_FILE).exists():
                print(f"missing or unfinished cell {cell}: left out of the table", flush=True)
                continue
            rows += cell_rows(pd.read_csv(cell / names.CURVE_FILE), pd.read_csv(cell / names.EVAL_FILE), "peglab",
                              algo, seed, args.marks, num_envs, x_lo)
    return rows


def cell_label(cell: Path) -> str:
    """`peglab`, and the cell's identity overrides beyond the budget (`scale.*`) where it has some (provenance.json):
    `peglab algo.value_clip_rule=clipped` stands apart from the defaults' cells."""
    from peglab.cells.identity import label

    prov = cell / names.PROVENANCE_FILE
    over = json.loads(prov.read_text()).get("identity", {}) if prov.exists() else {}
    return " ".join(["peglab", label({k: v for k, v in over.items() if not k.startswith("scale.")})]).rstrip()


def given_cells(args) -> tuple[list[dict], list[tuple[str, str, int, pd.DataFrame]]]:
    """`--cells`: finished cell folders of any sweep, each labelled `cell_label`, at the marks it evaluated that
    `--marks` names (the table rows, the training curves)."""
    from omegaconf import OmegaConf

    rows, runs = [], []
    for cell in args.cells:
        if not (cell / names.DONE_FILE).exists():
            print(f"unfinished cell {cell}: left out of the table", flush=True)
            continue
        cfg = OmegaConf.load(cell / names.CONFIG_FILE)
        curve, evals = pd.read_csv(cell / names.CURVE_FILE), pd.read_csv(cell / names.EVAL_FILE)
        label, seed = cell_label(cell), int(cfg.seed)
        marks = [m for m in args.marks if m in set(evals[names.EVAL_MARK])]
        rows += cell_rows(curve, evals, label, cfg.algo.name, seed, marks, cfg.env.num_envs, cfg.env.u_x_clip[0])
        runs.append((label, cfg.algo.name, seed, curve[curve.metric == names.TRAIN_RETURN]))
    return rows, runs


def resume_points(every: int | None, align: int | None, last: int) -> list[int]:
    """Where a run that can stop and go on saves its state: about every `every` episodes, each rounded to the
    nearest multiple of `align` (the episodes at which a save holds no half-done episode), before `last`."""
    if not every or not align:
        return []
    return sorted(p for p in {max(1, round(k * every / align)) * align for k in range(1, last // every + 1)}
                  if p < last)


def other_seed(impl: str, seed: int, overrides: list[str], marks: list[int], path: str,
               resume_every: int | None = None) -> str:
    """Train another implementation of ppo_tc with `seed`; at each mark evaluate its mean action as a peglab cell does
    (same protocol, same test trajectories) and keep its weights (`<path stem>-ep<mark>.pt`); write the rows' data
    and the whole training curve to `path` (JSON). An implementation that can stop and go on (`save`) saves its
    state at `resume_points` to `<path>.state` and, rerun, goes on from there: an interrupted benchmark loses at
    most `resume_every` episodes."""
    import torch

    from peglab.cli import compose
    from peglab.evaluation.failures import CLASSES
    from peglab.evaluation.protocol import rollout_test_set

    torch.set_num_threads(1)
    cfg = compose([*overrides, "algo=ppo_tc", f"seed={seed}"])
    kind, state = others.IMPLS[impl], Path(path + ".state")
    if state.exists():
        run, out = kind.restore(cfg, state)
        print(f"{impl} seed {seed}: going on from episode {len(run.returns())} ({state})", flush=True)
    else:
        run, out = kind(cfg), {"impl": impl, "seed": seed, "marks": {}}

    saves, start = resume_points(resume_every, run.resume_every, max(marks)), len(run.returns())
    for stop in sorted({*marks, *saves}):
        if stop <= start and (stop not in marks or str(stop) in out["marks"]):
            continue  # done before the state was saved
        run.train_to(stop)
        if stop in marks:
            with torch.no_grad():
                res = rollout_test_set(cfg, others.MeanAction(run), "train")
            cols = {k: v.tolist() for k, v in res.items()}
            cols[names.FAILURE_CLASS] = [CLASSES[c] for c in cols[names.FAILURE_CLASS]]
            weights = Path(f"{path[:-len('.json')]}-ep{stop}.pt")  # kept: a later check needs no retraining
            torch.save(run.weights(), weights)
            out["marks"][str(stop)] = {"eval": cols, "train_returns": run.returns()[-cfg.env.num_envs:],
                                       "action_std": run.action_std(), "weights": weights.name}
            print(f"{impl} seed {seed}: mark {stop} evaluated", flush=True)
        if stop in saves:
            run.save(state, out)
    out["curve"] = run.curve()
    Path(path).write_text(json.dumps(out))
    state.unlink(missing_ok=True)  # the JSON is the finished run
    return path


def other_path(args, impl: str, seed: int) -> Path:
    return args.out / args.name / f"{impl}-seed{seed}.json"


def run_others(args) -> None:
    todo = [(impl, s) for impl in args.impls for s in args.seeds if not other_path(args, impl, s).exists()]
    (args.out / args.name).mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(other_seed, impl, s, cell_overrides(args), args.marks, str(other_path(args, impl, s)),
                               args.resume_every) for impl, s in todo]
        for f in futures:
            print("done:", f.result(), flush=True)


def other_rows(args, x_lo: float) -> list[dict]:
    rows = []
    for impl in args.impls:
        for seed in args.seeds:
            path = other_path(args, impl, seed)
            if not path.exists():
                print(f"missing {path}: left out of the table", flush=True)
                continue
            data = json.loads(path.read_text())
            for mark in args.marks:
                m = data["marks"][str(mark)]
                rows.append(eval_row(impl, "ppo_tc", seed, mark, pd.DataFrame(m["eval"]), m["train_returns"],
                                     m["action_std"], x_lo))
    return rows


def _pct(v: float) -> str:
    return f"{100 * v:.1f}%"


def _span(g: pd.DataFrame, col: str, fmt=lambda v: f"{v:.0f}") -> str:
    return f"{fmt(g[col].mean())} [{fmt(g[col].min())}, {fmt(g[col].max())}]"


def table(rows: list[dict]) -> str:
    """Per-seed rows, then per (impl, algo, mark) the mean over seeds with [min, max]."""
    cols = ["impl", "algo", "seed", "mark", "train return", "det. return", "> 0.4", "> 0.2", "final |e_x|",
            "final |e_f|", "action std", "x at edge", "no contact", "failures > 0.4"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append(f"| {r['impl']} | {r['algo']} | {r['seed']} | {r['mark']} | {r['train_return']:.0f} | "
                     f"{r['det_return']:.0f} | {_pct(r['frac_gt_0.4'])} | {_pct(r['frac_gt_0.2'])} | "
                     f"{r['final_e_x']:.3f} | {r['final_e_f']:.3f} | {r['action_std']:.3f} | {_pct(r['x_at_edge'])} | "
                     f"{_pct(r['no_contact'])} | {r['failures_gt_0_4']} |")
    three = lambda v: f"{v:.3f}"  # noqa: E731
    if rows:
        for (impl, algo, mark), g in pd.DataFrame(rows).groupby(["impl", "algo", "mark"], sort=False):
            lines.append(f"| {impl} | {algo} | mean (n={len(g)}) | {mark} | {_span(g, 'train_return')} | "
                         f"{_span(g, 'det_return')} | {_span(g, 'frac_gt_0.4', _pct)} | "
                         f"{_span(g, 'frac_gt_0.2', _pct)} | {_span(g, 'final_e_x', three)} | "
                         f"{_span(g, 'final_e_f', three)} | {_span(g, 'action_std', three)} | "
                         f"{_span(g, 'x_at_edge', _pct)} | {_span(g, 'no_contact', _pct)} | |")
    return "\n".join(lines) + "\n"


def curves(args) -> list[tuple[str, str, int, pd.DataFrame]]:
    """Every finished run's per-episode training returns (`iteration`, `episodes`, `value`), peglab's and the
    others' (a JSON written before the curve was kept has none)."""
    out = []
    for algo in args.algos:
        for seed in args.seeds:
            cell = cell_dir([*cell_overrides(args), f"algo={algo}", f"seed={seed}"])
            if (cell / names.DONE_FILE).exists():
                curve = pd.read_csv(cell / names.CURVE_FILE)
                out.append(("peglab", algo, seed, curve[curve.metric == names.TRAIN_RETURN]))
    for impl in args.impls:
        for seed in args.seeds:
            path = other_path(args, impl, seed)
            data = json.loads(path.read_text()) if path.exists() else {}
            if "curve" in data:
                out.append((impl, "ppo_tc", seed, pd.DataFrame(data["curve"])))
    return out


def verdicts(runs: list[tuple[str, str, int, pd.DataFrame]]) -> str:
    """Each run's training curve judged by the report's rules (peglab.aggregate.curve_rules): collapsed or not,
    its best and final smoothed return, its drops."""
    from peglab.aggregate import curve_rules

    lines = [f"Training curves, by the report's rule ({curve_rules.COLLAPSE_RULE}):", ""]
    for impl, algo, seed, rows in runs:
        verdict = curve_rules.judge(curve_rules.smoothed(rows))
        lines.append(f"- {impl} {algo} seed {seed}: {verdict.text() if verdict else 'no episodes'}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out = args.out.resolve()
    if args.cells:
        write_table(args, *given_cells(args))
        return 0
    rc = run_peglab(args) if args.algos else 0
    if args.algos and "ppo_tc" not in args.algos:
        args.impls = []
    run_others(args)
    from peglab.cli import compose

    env = compose(cell_overrides(args)).env
    rows = peglab_rows(args, env.num_envs, env.u_x_clip[0]) + other_rows(args, env.u_x_clip[0])
    write_table(args, rows, curves(args))
    return rc


def write_table(args, rows: list[dict], runs: list[tuple[str, str, int, pd.DataFrame]]) -> None:
    """The table and the curves' verdicts, printed and written to `<out>/<name>/learning.md` and `.csv`."""
    text = table(rows) + "\n" + verdicts(runs)
    print(text)
    folder = args.out / args.name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "learning.md").write_text(text)
    with open(folder / "learning.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {folder / 'learning.md'} and learning.csv", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
