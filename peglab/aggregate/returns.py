"""What a policy's return is made of, per algorithm (`peglab returns`, issue 33): from the tidy files of
peglab.jobs.returns, a table of the return's parts (error and action change, the first second and after) and the
settling times, per cell and per arm with the seeds' spread, and a figure of one typical trajectory per arm.

Writes `returns_summary.csv` (one row per cell and one per arm: `seed` reads `all`), `returns.md` and `returns.png`;
with a certified arm (C-PPO), `returns.md` also tabulates where its slopes sit against their bounds (activity.csv).
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from peglab.names import RETURN_PARTS as PARTS
from peglab.names import SETTLE_COLUMNS as SETTLE

ARM = ("algo", "net_actor", "net_critic", "mark", "distribution")


def _per_cell(rows: pd.DataFrame) -> pd.DataFrame:
    """Means of the parts and the return over a cell's trajectories, the fraction settled and the median
    settling time (inf where half or more never settle)."""
    def one(g: pd.DataFrame) -> pd.Series:
        out = {p: g[p].mean() for p in (*PARTS, "return")}
        for s in SETTLE:
            out[f"{s}_settled"] = float((g[s] != math.inf).mean())
            out[f"{s}_median"] = float(g[s].median())
        out["n"] = len(g)
        return pd.Series(out)

    return rows.groupby([*ARM, "seed", "cell"], sort=True).apply(one, include_groups=False).reset_index()


def summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per cell, then per arm: the mean over seeds and, for each number, its min and max across the seeds."""
    cells = _per_cell(rows)
    value_cols = [c for c in cells.columns if c not in (*ARM, "seed", "cell", "n")]
    arms = []
    for key, g in cells.groupby(list(ARM), sort=True):
        row = dict(zip(ARM, key, strict=True), seed="all", cell=f"{len(g)} seeds", n=int(g["n"].sum()))
        for c in value_cols:
            row[c], row[f"{c}_lo"], row[f"{c}_hi"] = g[c].mean(), g[c].min(), g[c].max()
        arms.append(row)
    return pd.concat([cells, pd.DataFrame(arms)], ignore_index=True)


def _fmt(v: float) -> str:
    return "never" if v == math.inf else f"{v:.3g}"


def markdown(table: pd.DataFrame) -> str:
    """The per-arm rows (mean over seeds [min, max]) and every cell's, as markdown."""
    head = ["arm", "seeds", "return", "error, first s", "error, after", "action change, first s",
            "action change, after", "settled within 0.2 (median s)", "within 0.05 (median s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in table.iterrows():
        arm = f"{r['algo']} {r['net_actor']}/{r['net_critic']} @ {r['mark']} ({r['distribution']})"
        arm_row = r["seed"] == "all"
        cells = [arm, r["cell"] if arm_row else str(r["seed"])]
        cells += [_fmt(r[c]) + (f" [{_fmt(r[c + '_lo'])}, {_fmt(r[c + '_hi'])}]" if arm_row else "")
                  for c in ("return", *PARTS)]
        cells += [f"{100 * r[s + '_settled']:.1f}% ({_fmt(r[s + '_median'])})" for s in SETTLE]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


ACTIVITY = ("at_h_lo_x", "at_h_lo_f", "at_h_hi_x", "at_h_hi_f", "slope_x", "slope_f")


def activity_markdown(activity: pd.DataFrame) -> str:
    """Per arm, mark and kind of state: the mean over seeds [min, max] of the fractions of states whose slope sits
    at a bound (within 1%), per channel, and the median slopes."""
    head = ["arm", "mark", "states", "seeds", "at h_lo, x", "at h_lo, f", "at h_hi, x", "at h_hi, f", "slope x",
            "slope f"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = ["algo", "net_actor", "net_critic", "mark", "states"]
    for (algo, actor, critic, mark, states), g in activity.groupby(keys, sort=True):
        cells = [f"{algo} {actor}/{critic}", str(mark), states, str(len(g))]
        for c in ACTIVITY:
            fmt = (lambda v: f"{100 * v:.1f}%") if c.startswith("at_") else (lambda v: f"{v:.3g}")
            cells.append(f"{fmt(g[c].mean())} [{fmt(g[c].min())}, {fmt(g[c].max())}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(trace: pd.DataFrame, path: Path) -> Path:
    """One typical trajectory per arm (its first seed's median-return one): position against x_d, contact
    force against f_d, and the two commands, over the training horizon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for (algo, actor, critic), g in trace.groupby(["algo", "net_actor", "net_critic"], sort=True):
        first = g[g["seed"] == g["seed"].min()]
        label = f"{algo} {actor}/{critic} seed {first['seed'].iloc[0]}"
        t = first["t"]
        line = axes[0, 0].plot(t, first["x"], label=label)[0]
        axes[0, 0].axhline(first["x_d"].iloc[0], color=line.get_color(), ls=":", lw=0.8)
        axes[0, 1].plot(t, first["f_d"] - first["e_f"], color=line.get_color())
        axes[0, 1].axhline(first["f_d"].iloc[0], color=line.get_color(), ls=":", lw=0.8)
        axes[1, 0].plot(t, first["u_x"], color=line.get_color())
        axes[1, 1].plot(t, first["u_z"], color=line.get_color())
    for ax, title in zip(axes.flat, ("position x (dotted: x_d)", "contact force f (dotted: f_d)",
                                     "position command u_x", "height command u_z"), strict=True):
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("One typical test trajectory per arm (the median return's)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def returns_report(folder: Path | str) -> list[Path]:
    """returns_summary.csv, returns.md and returns.png in `folder` from its returns.csv and returns_trace.csv."""
    folder = Path(folder)
    try:
        rows = pd.read_csv(folder / "returns.csv")
        trace = pd.read_csv(folder / "returns_trace.csv")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{folder}: returns.csv / returns_trace.csv cannot be read ({exc})") from exc
    table = summary(rows)
    csv = folder / "returns_summary.csv"
    table.to_csv(csv, index=False)
    text = ("# The return taken apart\n\nMean over each cell's test trajectories (the training horizon); per arm the "
            "mean over seeds [min, max]. Parts are <= 0 and sum to the return.\n\n" + markdown(table))
    path = folder / "activity.csv"
    activity = pd.read_csv(path) if path.exists() and path.stat().st_size else pd.DataFrame()
    if len(activity):
        text += ("\n## Where the certified slopes sit\n\nThe slope du_c / de_c of each certified policy at every "
                 "20th state of 200 trajectories: `test` the deterministic policy's on the evaluation's draws, "
                 "`training` the mean plus its exploration noise at that mark on the training distribution; the "
                 "fraction within 1% of its lower / upper bound, per channel, and the median slope; mean over "
                 "seeds [min, max].\n\n" + activity_markdown(activity))
    md = folder / "returns.md"
    md.write_text(text)
    return [csv, md, figure(trace, folder / "returns.png")]
