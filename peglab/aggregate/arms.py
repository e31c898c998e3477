"""The arms of a sweep folder that is not (only) the paper's presets: report/arms.md, arms.csv, arms_seeds.csv and
arms.png / .pdf (torch-free).

An arm is the cells that differ only in seed: the same algo, net widths and identity overrides (provenance.json's
`identity`, peglab.cells.identity), beyond those every trained cell of the folder shares. Its label names its algo, its
net and every swept key (a key some arm overrides): the value the arm sets, or, for an arm that does not set it,
the default its own config.yaml holds, marked `(default)`: `ppo_tc 3x32 algo.lr=0.0001 (default)` beside
`ppo_tc 3x32 algo.lr=0.0003`.

Which folders get it: peglab.aggregate.sweep_kind. Its pool may hold cells whose scale sections differ (a
`-m scale.episodes=...` sweep: `load_pool(mixed_scale=True)`): arms.md names the keys, and each arm is read under
its own cells' scale (`arm_scale`).

Numbers, per arm (arms.csv; each seed's in arms_seeds.csv): the training return (the mean over a cell's last 10%
of episodes, `tables.final_returns`), and at the arm's last evaluation mark, per distribution, the deterministic
policy's return over the first train_horizon steps and the fractions of test trajectories with final error above
0.4 and 0.2 (`metrics.EVAL_METRICS`), and the stability audit's eq_missing, eq_unstable and not_certified; each
as the median over the seeds and their range (few seeds: no interval pretends to more).
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from peglab import names
from peglab.aggregate.cells import Cell
from peglab.aggregate.confusion import CONFUSION_CSV, confusion_summary, confusion_table
from peglab.aggregate.data import Pool, _is_general, _trained, arm_words, common_overrides, swept_keys
from peglab.aggregate.markdown import md_table
from peglab.aggregate.metrics import evaluate
from peglab.aggregate.plots import _count, _plot, _save, _title, arm_colours
from peglab.aggregate.sweep_kind import Split, arm_key, beyond_shared
from peglab.aggregate.tables import arm_rows, final_returns, pi_rows, seed_curves
from peglab.cells.identity import flatten, format_value, label
from peglab.schema import budget
from peglab.schema.presets import Arm

ARMS_MD, ARMS_CSV, ARMS_SEEDS_CSV, ARMS_FIGURE = "arms.md", "arms.csv", "arms_seeds.csv", "arms"
EVAL_VALUES = (names.EVAL_RETURN, names.FRAC_ERR_GT_04, names.FRAC_ERR_GT_02)
STATS = ("median", "min", "max")
ID_COLUMNS = ["arm", "algo", "actor", "critic", "overrides"]


# ------------------------------------------------------------------------------------------------ the arms
@dataclass(frozen=True)
class ArmCells:
    arm: Arm  # the Pool's key of its rows (`tables.arm_rows`)
    label: str
    overrides: dict  # beyond what the folder's trained cells share
    cells: tuple[Cell, ...]  # by seed


def _sort_value(v) -> tuple:
    return (0, float(v), "") if isinstance(v, int | float) and not isinstance(v, bool) else (1, 0.0, format_value(v))


def find_arms(pool: Pool) -> tuple[list[ArmCells], dict, list[str]]:
    """The folder's trained arms (training cells, any status) in (algo, widths, swept values) order, the overrides
    every trained cell shares, and the swept keys."""
    trained = [c for c in pool.cells if _trained(c) and not _is_general(c)]
    shared = common_overrides(trained)
    groups: dict[tuple, list[Cell]] = {}
    for c in trained:
        groups.setdefault((*arm_key(c), pool.variant_of(c)), []).append(c)
    swept = list(swept_keys(trained, shared))
    out = []
    for (algo, actor, critic, variant), members in groups.items():
        over = beyond_shared(members[0], shared)
        words = arm_words(members[0], over, swept)
        net = f"3x{actor}" if actor == critic else f"3x{actor}/3x{critic}"
        out.append(ArmCells(Arm(algo, int(actor), int(critic), variant), " ".join([f"{algo} {net}", *words]), over,
                            tuple(sorted(members, key=lambda c: c.config.get("seed", 0)))))
    config_of = lambda a, k: a.overrides.get(k, flatten(a.cells[0].config).get(k))  # noqa: E731
    out.sort(key=lambda a: (a.arm.algo, a.arm.actor, a.arm.critic, *(_sort_value(config_of(a, k)) for k in swept)))
    return out, shared, swept


def last_mark(pool: Pool, arm: Arm) -> int | None:
    ev = arm_rows(pool.eval, arm)
    return int(ev[names.EVAL_MARK].max()) if not ev.empty else None


def _distributions(df: pd.DataFrame) -> list[str]:
    found = set(df[names.DISTRIBUTION]) if not df.empty else set()
    return sorted(found, key=lambda d: (d != "train", d))


def _episodes(curve: pd.DataFrame, seed) -> float:
    """The last training episode a seed's curve holds (NaN: none yet)."""
    mine = curve[curve["seed"] == seed] if not curve.empty else curve
    return int(mine["episodes"].max()) if len(mine) else math.nan


def seeds_table(pool: Pool, arms: list[ArmCells]) -> pd.DataFrame:
    """One row per (arm, seed): the cell, its status, its training return, and at the arm's last mark each
    distribution's `<metric>/<distribution>` and `audit/<metric>/<distribution>` (NaN where the seed has none)."""
    audit = pool.audit[pool.audit["source"] == "training"] if not pool.audit.empty else pool.audit
    eval_dists, audit_dists = _distributions(pool.eval), _distributions(audit)
    # the audit metrics these cells' tasks write (the motor's audit has no certified set: no not_certified)
    shown = [m for m in names.AUDIT_SHOWN if audit.empty or m in set(audit["metric"])]
    columns = [*ID_COLUMNS, "seed", "cell", "status", "episodes", names.TRAIN_RETURN_LAST, "mark",
               *(f"{m}/{d}" for d in eval_dists for m in EVAL_VALUES),
               *(f"audit/{m}/{d}" for d in audit_dists for m in shown)]
    rows = []
    for a in arms:
        returns = final_returns(pool, a.arm)
        curve = arm_rows(pool.curve, a.arm)
        mark = last_mark(pool, a.arm)
        ev = arm_rows(pool.eval, a.arm)
        au = arm_rows(audit, a.arm)
        for c in a.cells:
            seed = c.config.get("seed")
            row = {"arm": a.label, "algo": a.arm.algo, "actor": a.arm.actor, "critic": a.arm.critic,
                   "overrides": label(a.overrides), "seed": seed, "cell": c.root.name, "status": c.status,
                   "episodes": _episodes(curve, seed),
                   names.TRAIN_RETURN_LAST: float(returns[seed]) if seed in returns.index else math.nan, "mark": mark}
            if mark is not None:
                at = ev[(ev["seed"] == seed) & (ev[names.EVAL_MARK] == mark)]
                for d, g in at.groupby(names.DISTRIBUTION):
                    values = evaluate(g)
                    row |= {f"{m}/{d}": values[m] for m in EVAL_VALUES}
                if not au.empty:
                    at = au[(au["seed"] == seed) & (au[names.EVAL_MARK] == mark) & au["metric"].isin(names.AUDIT_SHOWN)]
                    row |= {f"audit/{r['metric']}/{r[names.DISTRIBUTION]}": float(r["value"])
                            for _, r in at.iterrows()}
            rows.append(row)
    return pd.DataFrame(rows, columns=columns)


def arms_table(seeds: pd.DataFrame, arms: list[ArmCells]) -> pd.DataFrame:
    """One row per arm: seeds (its cells, any status), cells done, seeds_at_mark (those evaluated at the arm's last
    mark), and each value of `seeds_table` as `<value>_median`, `_min`, `_max` over the seeds that have it."""
    values = [c for c in seeds.columns if c == names.TRAIN_RETURN_LAST or "/" in c]
    columns = [*ID_COLUMNS, "seeds", "cells_done", "mark", "seeds_at_mark",
               *(f"{v}_{s}" for v in values for s in STATS)]
    rows = []
    for a in arms:
        s = seeds[seeds["arm"] == a.label]
        evaluated = [c for c in values if c.split("/")[0] in EVAL_VALUES]
        at_mark = int(s[evaluated].notna().any(axis=1).sum()) if evaluated else 0
        row = {"arm": a.label, "algo": a.arm.algo, "actor": a.arm.actor, "critic": a.arm.critic,
               "overrides": label(a.overrides), "seeds": len(s), "cells_done": int((s["status"] == names.DONE).sum()),
               "mark": s["mark"].iloc[0] if len(s) else None, "seeds_at_mark": at_mark}
        for v in values:
            col = s[v].dropna().astype(float)
            row |= {f"{v}_median": col.median(), f"{v}_min": col.min(), f"{v}_max": col.max()} if len(col) else {}
        rows.append(row)
    return pd.DataFrame(rows, columns=columns)


# ------------------------------------------------------------------------------------------------ arms.md
def _number(x: float) -> str:
    """A return as it reads: -11109, -812.4, -0.5012 (no exponent for a return of thousands)."""
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.4g}"


def _spread(table_row: pd.Series, value: str, fraction: bool) -> str:
    """`median [min, max]` of one value of arms.csv's row, `n/a` where no seed has it."""
    med = table_row.get(f"{value}_median", math.nan)
    if med is None or (isinstance(med, float) and math.isnan(med)):
        return "n/a"
    f = (lambda x: f"{100 * x:.3g}%") if fraction else _number  # noqa: E731
    lo, hi = table_row[f"{value}_min"], table_row[f"{value}_max"]
    return f(med) if lo == hi else f"{f(med)} [{f(lo)}, {f(hi)}]"


def _dists_of(columns) -> list[str]:
    """The distributions of arms.csv's or arms_seeds.csv's `.../<distribution>[_<stat>]` columns, train first."""
    found = {c.rsplit("/", 1)[1].removesuffix("_median").removesuffix("_min").removesuffix("_max")
             for c in columns if "/" in c}
    return sorted(found, key=lambda d: (d != "train", d))


def _mark(value) -> str:
    return "none yet" if value is None or (isinstance(value, float) and math.isnan(value)) else str(int(value))


def md_rows(table: pd.DataFrame) -> tuple[list[dict], list[dict]]:
    """arms.md's two tables: per arm (training), and per (arm, distribution) at the arm's last mark."""
    training = [{"arm": r["arm"], "seeds": r["seeds"], "cells done": r["cells_done"],
                 "training return, last 10% of episodes: median [range]": _spread(r, names.TRAIN_RETURN_LAST, False)}
                for _, r in table.iterrows()]
    dists = _dists_of(table.columns)
    marks = []
    for _, r in table.iterrows():
        for d in dists:
            row = {"arm": r["arm"], "distribution": d, "mark": _mark(r["mark"]),
                   "seeds at mark": r["seeds_at_mark"],
                   "deterministic return": _spread(r, f"{names.EVAL_RETURN}/{d}", False),
                   "final error > 0.4": _spread(r, f"{names.FRAC_ERR_GT_04}/{d}", True),
                   "final error > 0.2": _spread(r, f"{names.FRAC_ERR_GT_02}/{d}", True)}
            row |= {f"audit {m}": _spread(r, f"audit/{m}/{d}", True) for m in names.AUDIT_SHOWN
                    if any(c.startswith(f"audit/{m}/") for c in table.columns)}
            marks.append(row)
    return training, marks


def scale_sentence(pool: Pool) -> str:
    """arms.md's line on the budget: the scale's, or, where the cells differ in some scale keys (a
    `-m scale.episodes=...` sweep), those named as each arm's own."""
    sc = pool.scale
    if not pool.varies:
        return (f"Scale `{sc.get('name')}`: {sc.get('episodes')} training episodes per cell, evaluation at "
                f"{sc.get('eval_marks')} on {sc.get('eval_trajectories')} trajectories.{budget.sentence(pool.wide)}")
    shown = [f"{sc['episodes']} training episodes per cell" if "episodes" in sc else None,
             f"evaluation at {sc['eval_marks']}" if "eval_marks" in sc else None,
             f"{sc['eval_trajectories']} test trajectories" if "eval_trajectories" in sc else None]
    shared = ", ".join(x for x in shown if x)
    return (f"Scale `{sc.get('name')}`" + (f": {shared}" if shared else "") + ". The cells differ in "
            + ", ".join(f"`scale.{k}`" for k in pool.varies) + ": each arm ran its own cells' (their config.yaml), "
            "and its curve and last mark are its own." + budget.sentence(pool.wide))


def arm_scale(pool: Pool, a: ArmCells) -> Pool:
    """The pool read under the scale the arm's cells ran, where the folder's cells do not share one."""
    own = a.cells[0].config.get("scale") if pool.varies and a.cells else None
    return pool.with_scale(own) if own else pool


def write_arms_md(pool: Pool, out: Path, split: Split, arms: list[ArmCells], shared: dict, swept: list[str],
                  table: pd.DataFrame, confusion: pd.DataFrame) -> Path:
    from peglab.cells.store import atomic_write

    training, marks = md_rows(table)
    extra = {id(c) for c in split.extra}
    outside = [a.label for a in arms if any(id(c) in extra for c in a.cells)]
    intro = (f"This folder is a preset sweep ({split.why}), but the paper's report could not be made of it "
             f"({split.refused}): every trained arm is compared here instead."
             if split.refused else
             f"This folder is a preset sweep ({split.why}) that also holds arms outside the presets' cells "
             f"({', '.join(f'`{x}`' for x in outside)}; peglab.aggregate.sweep_kind gives the rule): every trained "
             "arm is compared here; the paper's report (report.md) reads the preset cells only."
             if split.preset else
             f"This folder is not a preset sweep ({split.why}): its arms are compared here, and the paper's claims, "
             "which need the presets' cells, are not made.")
    cells = [{"arm": a.label, "seed": c.config.get("seed"), "status": c.status, "cell": c.root.name,
              "problem": c.problem} for a in arms for c in a.cells]
    parts = [f"# peglab arms: {out.parent}\n", intro + "\n",
             "An arm is the cells that differ only in seed: the same algo, net widths and identity overrides "
             "(provenance.json's `identity`)."
             + (f" Swept: {', '.join(f'`{k}`' for k in swept)}; an arm that does not set a swept key runs the "
                "default its config.yaml holds, marked `(default)`." if swept else "")
             + (f" Every trained cell here also overrides `{label(shared)}`." if shared else "") + "\n",
             scale_sentence(pool) + "\n",
             *([f"**Partial** (`--partial`): {_count(len(pool.partial), 'unfinished cell')} read up to the last row "
                "each wrote (unverified).\n"] if pool.partial else []),
             f"Median over the seeds [their range]; each seed's value in `{ARMS_SEEDS_CSV}`, the same numbers as "
             f"columns in `{ARMS_CSV}` (`<value>_median`, `_min`, `_max`); figure `{ARMS_FIGURE}.png` / `.pdf`. A "
             "training return is the mean over a cell's last 10% of episodes; the rest is measured at the arm's "
             "last evaluation mark: the deterministic policy's return over the first train_horizon steps, the "
             "fractions of test trajectories with final error above 0.4 and 0.2, and the stability audit's "
             "fractions of (mu, goal) draws (`pred_gt_0.2` / `_0.4`: predicted final error above 0.2 / 0.4; "
             "`eq_missing`, `eq_unstable`)"
             + (" and of sampled states (`not_certified`). " if any(c.startswith("audit/not_certified/")
                                                                    for c in table.columns) else ". ") +
             "Only done, verified cells are in the numbers (with `--partial` also the unfinished ones).\n",
             "## Training", md_table(training),
             "## At each arm's last mark", md_table(marks),
             *(["## PI baseline (algo=pi, no learning)", md_table(pi_rows(pool))] if not pool.pi_eval.empty else []),
             "## The audit, trajectory by trajectory",
             f"Each test trajectory's predicted final error (from its own (mu, goal), no rollout) against its "
             f"measured one, pooled over seeds and marks (per point in `{CONFUSION_CSV}`; report.md's section of "
             f"the same name says how to read it).\n", md_table(confusion_summary(confusion)),
             "## Cells", md_table(cells)]
    path = out / ARMS_MD
    atomic_write(path, "\n".join(p.strip("\n") + "\n" for p in parts))
    return path


def paper_note() -> str:
    """The line the paper's report.md of a preset sweep with extra arms gets under its title."""
    return (f"This folder also holds arms outside the presets' cells: the claims below read the preset cells only; "
            f"every trained arm is compared in [{ARMS_MD}]({ARMS_MD}), which names the extra ones.")


def pointer_report(out: Path, split: Split, paper_files: list[str]) -> Path:
    """report.md of a folder that gets no paper report: why, and where the comparison is. `paper_files`: the
    paper report's files, named as stale where an earlier aggregation left them."""
    from peglab.cells.store import atomic_write

    stale = [f for f in paper_files if (out / f).exists()]
    why = (f"This folder is a preset sweep ({split.why}), but the paper's report could not be made of it "
           f"({split.refused})" if split.refused else
           f"This folder is a preset sweep ({split.why}), but none of its preset cells is done yet"
           if split.preset else
           f"This sweep folder is not a preset sweep ({split.why}), so the paper's claims and figures, which need "
           "the presets' cells, are not made for it")
    parts = [f"# peglab report: {out}\n",
             f"{why}. Its arms are compared in [{ARMS_MD}]({ARMS_MD}): `{ARMS_CSV}` (one row per arm), "
             f"`{ARMS_SEEDS_CSV}` (one row per seed), `{ARMS_FIGURE}.png` / `.pdf`. Every done cell's results, per "
             "mark and metric: `../results.csv`.\n",
             *([f"Left from an earlier aggregation of this folder as a preset sweep, and stale: "
                f"{', '.join(f'`{f}`' for f in stale)}.\n"] if stale else [])]
    path = out / "report.md"
    atomic_write(path, "\n".join(p.strip("\n") + "\n" for p in parts))
    return path


# ------------------------------------------------------------------------------------------------ arms.png
ARM_LABEL_WIDTH = 70  # characters per line of an arm's label in the figure's key (fontsize 6, under two panels)


def arms_figure(pool: Pool, out: Path, arms: list[ArmCells], seeds: pd.DataFrame) -> list[Path]:
    """Left: each arm's training return, each seed thin (one point per collector batch, binned as
    `tables.seed_curves` bins it), their median bold. Then one panel per distribution: each seed's fraction of test
    trajectories with final error > 0.4 (circles) and > 0.2 (squares) at the arm's last mark, an arm per
    categorical position, their median a bar. The arms are numbered on the axes and named in the key beneath, so
    any number of arms and labels of any length read; each label keeps its colour (`plots.arm_colours`)."""
    plt = _plot()
    dists = [d for d in _distributions(pool.eval) if f"{names.FRAC_ERR_GT_04}/{d}" in seeds.columns]
    fig, axes = plt.subplots(1, 1 + len(dists), figsize=(5.6 * (1 + len(dists)), 4.4), squeeze=False)
    axes = axes[0]
    ax = axes[0]
    colours = arm_colours(a.label for a in arms)
    drawn = False
    for i, a in enumerate(arms, 1):
        per_seed = seed_curves(arm_scale(pool, a), a.arm)
        if per_seed.empty:
            continue
        drawn = True
        for _, g in per_seed.groupby("seed"):
            ax.plot(g["episode"], g["value"], color=colours[a.label], lw=0.7, alpha=0.45)
        centre = per_seed.groupby("episode")["value"].median()
        ax.plot(centre.index, centre.to_numpy(), color=colours[a.label], lw=2, marker="." if len(centre) < 3 else None)
        ax.annotate(str(i), (centre.index[-1], centre.iloc[-1]), xytext=(3, 0), textcoords="offset points",
                    fontsize=7, color=colours[a.label], va="center")
    ax.set_xlabel("training episodes reached (one point per collector batch)")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel("training return per episode (batch mean)")
    ax.set_title("training return: thin each seed, bold their median", fontsize=9)
    if not drawn:
        ax.text(0.5, 0.5, "no training curve yet", transform=ax.transAxes, ha="center")
    key = [plt.Line2D([], [], color=colours[a.label], lw=2) for a in arms]
    names_ = [textwrap.fill(f"{i}: {a.label} ({_count(len(a.cells), 'seed')})", ARM_LABEL_WIDTH)
              for i, a in enumerate(arms, 1)]
    fig.legend(key, names_, fontsize=6, loc="upper left", bbox_to_anchor=(0.0, 0.0), frameon=False,
               ncol=max(1, min(len(arms), len(axes))))
    marks = [last_mark(pool, a.arm) for a in arms]
    one_mark = len(set(marks)) == 1 and marks[0] is not None
    ticks = [str(i) + (f"\n({m})" if m is not None and not one_mark else "") for i, m in enumerate(marks, 1)]
    axis = "arm (numbered as in the key below)" + (f", at episode {marks[0]}" if one_mark else
                                                    ": (episode of its last mark)")
    for ax, d in zip(axes[1:], dists, strict=True):
        for i, a in enumerate(arms):
            s = seeds[seeds["arm"] == a.label]
            for col, marker, dx in ((f"{names.FRAC_ERR_GT_04}/{d}", "o", -0.15),
                                    (f"{names.FRAC_ERR_GT_02}/{d}", "s", 0.15)):
                v = s[col].dropna().to_numpy(float)
                if not len(v):
                    continue
                jitter = np.linspace(-0.05, 0.05, len(v)) if len(v) > 1 else np.zeros(1)
                ax.scatter([i + dx], [100 * float(np.median(v))], marker="_", s=260, color=colours[a.label],
                           linewidths=2, zorder=3)
                ax.scatter(i + dx + jitter, 100 * v, marker=marker, s=22, facecolors="white",
                           edgecolors=colours[a.label], linewidths=0.9, zorder=4)
        for marker, text in (("o", "final error > 0.4 (each seed)"), ("s", "final error > 0.2 (each seed)")):
            ax.scatter([], [], marker=marker, facecolors="none", edgecolors="k", label=text)
        ax.scatter([], [], marker="_", s=120, color="k", label="median of the seeds")
        ax.set_xticks(range(len(arms)), ticks, fontsize=7)
        ax.set_xlabel(axis)
        ax.set_xlim(-0.6, len(arms) - 0.4)
        ax.set_yscale("symlog", linthresh=0.01)  # percent: linear below 0.01%, so 0.01-1% reads beside 100%
        ax.set_ylim(-0.003, 140)
        ax.set_yticks([0, 0.01, 0.1, 1, 10, 100], ["0%", "0.01%", "0.1%", "1%", "10%", "100%"])
        ax.set_ylabel("% of test trajectories (symlog)")
        ax.set_title(f"{d} distribution: final error at each arm's last mark", fontsize=9)
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)  # beside: no point hidden
    where = "/".join(out.parent.resolve().parts[-2:])
    _title(fig, f"Arms of {where} ({_count(len(arms), 'arm')}, by seed): training return and final "
                "errors at each arm's last evaluation mark", width=60 * len(axes))
    return _save(fig, out, ARMS_FIGURE)


def write_arms(pool: Pool, out: Path, split: Split) -> list[Path]:
    """arms.csv, arms_seeds.csv, arms.png / .pdf and arms.md of one sweep folder's pool (every cell of it)."""
    arms, shared, swept = find_arms(pool)
    seeds = seeds_table(pool, arms)
    table = arms_table(seeds, arms)
    seeds.to_csv(out / ARMS_SEEDS_CSV, index=False)
    table.to_csv(out / ARMS_CSV, index=False)
    confusion = confusion_table(pool)
    confusion.to_csv(out / CONFUSION_CSV, index=False)
    return [out / ARMS_CSV, out / ARMS_SEEDS_CSV, out / CONFUSION_CSV, *arms_figure(pool, out, arms, seeds),
            write_arms_md(pool, out, split, arms, shared, swept, table, confusion)]

