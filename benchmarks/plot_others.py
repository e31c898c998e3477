"""Another implementation's training curves beside peglab's cells of the same arm, in one figure.

Each run's smoothed training return (the report's rule: `peglab.aggregate.curve_rules.smoothed`, the mean of the
trailing 100 episodes at each collector batch), its deterministic policy's return at each evaluated mark (dashed,
markers), and a cross where the collapse rule puts an onset. The other implementation's runs are
`benchmarks.learning`'s JSONs (finished) or `.state` files (going on); peglab's are cell folders.

    python -m benchmarks.plot_others OUT.png --others sb3-3x256/sb3-seed*.json* --cells cells/ppo_tc-net256c256-seed*
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks import learning, others
from peglab import names
from peglab.aggregate import curve_rules

COLOURS = {"peglab": "tab:blue", "sb3": "tab:red", "reference": "tab:green"}
MORE_COLOURS = ("tab:purple", "tab:orange", "tab:brown", "tab:olive", "tab:cyan", "tab:pink")  # other labels, in turn


Run = dict  # impl, seed, rows (curve rows: iteration, episodes, value), det ({mark: deterministic return}), going


def other_run(path: Path) -> Run:
    """A `benchmarks.learning` JSON (finished) or `.state` (going on) as a Run."""
    out, rows, going = others.read_run(path)
    rows = pd.DataFrame(rows)
    det = {int(m): float(np.mean(e["eval"][names.RETURN_TRAIN_HORIZON])) for m, e in out["marks"].items()}
    return dict(impl=out["impl"], seed=int(out["seed"]), rows=rows, det=det, going=going)


def cell_run(cell: Path) -> Run:
    """A peglab cell folder (its curve.csv and eval.csv, training distribution) as a Run, labelled
    `benchmarks.learning.cell_label`."""
    c = pd.read_csv(cell / names.CURVE_FILE)
    rows = c[c.metric == names.TRAIN_RETURN][["iteration", "episodes", "value"]]
    ev = pd.read_csv(cell / names.EVAL_FILE)
    ev = ev[ev[names.DISTRIBUTION] == "train"]
    det = ev.groupby(names.EVAL_MARK)[names.RETURN_TRAIN_HORIZON].mean().to_dict()
    return dict(impl=learning.cell_label(cell), seed=int(cell.name.split("-seed", 1)[1].split("-")[0]), rows=rows,
                det={int(m): float(v) for m, v in det.items()}, going=not (cell / names.DONE_FILE).exists())


def short(impl: str) -> str:
    """A run's label at its curve's end: its implementation, or for a cell labelled by overrides their values
    (`peglab algo.value_clip_rule=clipped` -> `clipped`; the legend names them in full)."""
    overrides = impl.split()[1:]
    return ",".join(o.split("=", 1)[1] for o in overrides) if overrides else impl


def spread(ys: list[float], gap: float) -> list[float]:
    """Label heights at least `gap` apart, each as near its own y as that allows (in the order of ys)."""
    order = sorted(range(len(ys)), key=lambda i: -ys[i])  # from the top down: the returns' top is the axes' edge
    placed = [0.0] * len(ys)
    for k, i in enumerate(order):
        placed[i] = ys[i] if k == 0 else min(ys[i], placed[order[k - 1]] - gap)
    return placed


def draw(runs: list[Run], out: Path, title: str) -> pd.DataFrame:
    """The figure at `out`; returns each run's verdict by the collapse rule (impl, seed, best, onset, final)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    verdicts, labelled, ends = [], set(), []
    extra = sorted({r["impl"] for r in runs} - set(COLOURS))
    colours = {**COLOURS, **{impl: MORE_COLOURS[i % len(MORE_COLOURS)] for i, impl in enumerate(extra)}}
    for run in sorted(runs, key=lambda r: (r["impl"], r["seed"])):
        impl, det, colour = run["impl"], run["det"], colours[run["impl"]]
        sm = curve_rules.smoothed(run["rows"])
        v = curve_rules.judge(sm)
        label = None if impl in labelled else f"{impl}: smoothed training return (each seed)"
        labelled.add(impl)
        ax.plot(sm["episode"], sm["smoothed"], color=colour, lw=1.2, label=label)
        marks = sorted(det)
        ax.plot(marks, [det[m] for m in marks], color=colour, ls="--", lw=0.8, marker="o", ms=3)
        note = f" (at {int(sm['episode'].iloc[-1])}, going on)" if run["going"] else ""
        ends.append((sm["episode"].iloc[-1], sm["smoothed"].iloc[-1], f"{short(impl)} {run['seed']}{note}", colour))
        if v is not None and v.collapsed:
            at = sm.loc[(sm["episode"] - v.onset).abs().idxmin()]
            ax.plot([at["episode"]], [at["smoothed"]], marker="x", ms=9, mew=2, color=colour)
        verdicts.append({"impl": impl, "seed": run["seed"], "episodes": int(sm["episode"].iloc[-1]),
                         "collapsed": bool(v and v.collapsed), "onset": v.onset if v else np.nan,
                         "best": v.best if v else np.nan, "final": v.final if v else np.nan})
    lo, hi = ax.get_ylim()
    for x in {e[0] for e in ends}:  # the labels of runs that end at the same episode, apart
        at_x = [e for e in ends if e[0] == x]
        for (_, _, text, colour), y in zip(at_x, spread([e[1] for e in at_x], 0.035 * (hi - lo)), strict=True):
            ax.annotate(text, (x, y), fontsize=7, color=colour, xytext=(4, 0), textcoords="offset points",
                        va="center")
    ax.plot([], [], color="k", ls="--", marker="o", ms=3, lw=0.8, label="deterministic policy at the marks")
    ax.plot([], [], color="k", ls="", marker="x", ms=8, mew=2, label="collapse onset (the report's rule)")
    ax.set_xlabel("training episode")
    ax.set_ylabel("return per episode (4000 steps)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.savefig(out, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return pd.DataFrame(verdicts)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="the figure (.png)")
    ap.add_argument("--others", type=Path, nargs="*", default=[], help="benchmarks.learning JSONs or .state files")
    ap.add_argument("--cells", type=Path, nargs="*", default=[], help="peglab cell folders")
    ap.add_argument("--title", default="training return of each seed, smoothed over 100 episodes")
    args = ap.parse_args(argv)
    runs = [other_run(p) for p in args.others] + [cell_run(c) for c in args.cells]
    print(draw(runs, args.out, args.title).to_string(index=False))


if __name__ == "__main__":
    main()
