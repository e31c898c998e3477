"""The figures of a sweep's report (matplotlib, PNG and PDF), each with the CSV of what it draws.

The house rules for a figure a reviewer reads: with at most `SEED_LINES_MAX` seeds, each seed is drawn (a thin
line or a point) with their median bold, and no interval; with more, the mean bold with its 95% t interval,
clipped to what the quantity can take (returns <= 0, fractions in [0, 1]) and the clip said in the title. Panels
without data are not drawn; thresholds that span decades get log axes; legends count in words that read
("1 point"); markers are hollow and layered so that none hides another.
"""

from __future__ import annotations

import textwrap
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

from peglab import names
from peglab.aggregate.confusion import CONFUSION_CSV, confusion_table
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.tables import (
    AUDIT_CSV,
    AUDIT_FACTOR,
    CURVE_COLUMNS,
    EQUILIBRIUM_RULE,
    FAILURE_CLASSES,
    FORCE_TOL,
    KNOBS_CSV,
    PAPER_GT_02,
    POSITION_TOL,
    arm_rows,
    audit_table,
    binned_curve,
    deterministic_returns,
    estimate,
    knobs_table,
    seed_curves,
    seed_failure_kinds,
    seeds_of,
    stability_table,
)


# ------------------------------------------------------------------------------------------------ figures
def _plot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, stem: str) -> list[Path]:
    paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
    for p in paths:
        fig.savefig(p, dpi=130, bbox_inches="tight")
    _plot().close(fig)
    return paths


SEED_LINES_MAX = 5  # up to this many seeds: each seed drawn and their median; more: the mean and its interval
TITLE_WIDTH = 110  # characters per title line at the figures' widths (fontsize 9)


def _title(fig, text: str, width: int = TITLE_WIDTH) -> None:
    """The figure's caption above its panels' own titles, wrapped to the figure's width (the saved PNG's tight
    box grows to hold it)."""
    fig.tight_layout()
    fig.suptitle(textwrap.fill(text, width), fontsize=9, y=1.0, va="bottom")


PALETTE_SIZE = 10  # matplotlib's default colour cycle, C0 ... C9


def arm_colours(labels) -> dict[str, str]:
    """Each arm label's colour, picked by the label itself (its CRC32 names a place in the colour cycle), so an arm
    keeps its colour whichever other arms a figure or a later aggregate shows; a label whose place another took
    takes the next free one, labels in sorted order (one set of arms always gets the same colours). Past
    PALETTE_SIZE arms colours repeat."""
    out: dict[str, str] = {}
    taken: set[int] = set()
    for lab in sorted(set(labels)):
        c = zlib.crc32(lab.encode()) % PALETTE_SIZE
        while c in taken and len(taken) < PALETTE_SIZE:
            c = (c + 1) % PALETTE_SIZE
        taken.add(c)
        out[lab] = f"C{c}"
    return out


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _centre(values: pd.Series) -> float:
    """The bold line through one arm's per-seed values at one x: their median for few seeds, else their mean."""
    return float(values.median() if len(values) <= SEED_LINES_MAX else values.mean())


def _curves_panel(ax, pool: Pool, arms: list[Arm], rows: list[dict], experiment: str) -> bool:
    """Per arm: each seed's training return as a thin line and their median bold (more than SEED_LINES_MAX
    seeds: the mean with its t interval, clipped to <= 0); the deterministic policy's return at each mark the same
    way, dashed with markers. Returns whether anything was drawn."""
    drawn, colours = False, arm_colours(a.label for a in arms)
    for arm in arms:
        per_seed = seed_curves(pool, arm)
        if per_seed.empty:
            continue
        drawn, color = True, colours[arm.label]
        c = binned_curve(pool, arm)
        n = int(c["n"].max())
        for _, g in per_seed.groupby("seed"):
            ax.plot(g["episode"], g["value"], color=color, lw=0.6, alpha=0.45)
        centre = per_seed.groupby("episode")["value"].agg(_centre)
        what = "median" if n <= SEED_LINES_MAX else "mean"
        ax.plot(centre.index, centre.to_numpy(), color=color, lw=2,
                label=f"{arm.label} training ({what} of {_count(n, 'seed')})")
        if n > SEED_LINES_MAX:
            ax.fill_between(c["episode"], c["lo"], c["hi"], color=color, alpha=0.15)
        med = per_seed.groupby("episode")["value"].median()
        rows += [{"experiment": experiment, "arm": arm.label, "algo": arm.algo, "actor": arm.actor,
                  "critic": arm.critic, "kind": "training", **r, "median": med.get(r["episode"], np.nan)}
                 for r in c.to_dict("records")]
        det = deterministic_returns(pool, arm)
        if det.empty:
            continue
        for _, g in det.groupby("seed"):
            ax.plot(g["mark"], g["value"], color=color, ls="--", lw=0.6, marker=".", ms=3, alpha=0.45)
        for mark, g in det.groupby("mark"):
            e = estimate(g["value"])
            rows.append({"experiment": experiment, "arm": arm.label, "algo": arm.algo, "actor": arm.actor,
                         "critic": arm.critic, "kind": "deterministic", "episode": mark, "mean": e.value,
                         "lo": e.lo, "hi": e.hi, "n": e.n, "median": float(g["value"].median())})
        centre = det.groupby("mark")["value"].agg(_centre)
        ax.plot(centre.index, centre.to_numpy(), color=color, ls="--", lw=2, marker="o", ms=4,
                label=f"{arm.label} deterministic policy")
    ax.set_xlabel("training episode")
    ax.set_ylabel("return per episode (4000 steps)")
    if drawn:
        ax.legend(fontsize=6)
    else:
        ax.text(0.5, 0.5, "no cells done", transform=ax.transAxes, ha="center")
    return drawn


def _has_curves(pool: Pool, arms: list[Arm]) -> bool:
    return any(not seed_curves(pool, a).empty for a in arms)


def curves_figure(pool: Pool, out: Path, experiment: str, panels: dict[str, list[Arm]]) -> list[Path]:
    """One panel per group of arms that has data (one "no cells done" panel when none has)."""
    plt = _plot()
    shown = {t: a for t, a in panels.items() if _has_curves(pool, a)} or {next(iter(panels)): []}
    fig, axes = plt.subplots(1, len(shown), figsize=(5.2 * len(shown), 3.8), squeeze=False, sharey=True)
    rows: list[dict] = []
    for ax, (title, arms) in zip(axes[0], shown.items(), strict=True):
        _curves_panel(ax, pool, arms, rows, experiment)
        ax.set_title(title, fontsize=9)
    left_out = [t for t in panels if t not in shown]
    _title(fig, f"{experiment}: return per episode, training (solid) and the deterministic policy at the marks "
                f"(dashed); thin: each seed; bold: their median (the mean and its 95% t interval, clipped to <= 0, "
                f"above {SEED_LINES_MAX} seeds)" + (f". No cells yet: {', '.join(left_out)}" if left_out else ""),
           width=int(TITLE_WIDTH * len(shown) / 3) + 40)
    pd.DataFrame(rows, columns=CURVE_COLUMNS).to_csv(out / f"{experiment}.csv", index=False)
    return _save(fig, out, experiment)


def _fraction_panel(ax, table: pd.DataFrame, arms: list[Arm]) -> None:
    """Per arm and threshold: each seed's fraction at each mark (points, nudged sideways) and their median (line);
    above SEED_LINES_MAX seeds, the mean with its t interval clipped to [0, 1]. The paper's one run beside them."""
    marks = sorted(table["mark"].unique()) if not table.empty else []
    step = (marks[1] - marks[0]) if len(marks) > 1 else max(marks[0], 1) if marks else 1
    colours = arm_colours(a.label for a in arms)
    for arm in arms:
        color = colours[arm.label]
        t = table[table["arm"] == arm.label].sort_values("mark") if not table.empty else table
        if t.empty:
            continue
        for thr, style, dx in ((0.4, "-o", -0.06), (0.2, "--s", 0.06)):
            per_seed = [seeds_of(x) for x in t[f"frac_gt_{thr}_per_seed"]]
            n = max(len(v) for v in per_seed)
            for mark, vals in zip(t["mark"], per_seed, strict=True):
                ax.scatter(np.full(len(vals), mark + dx * step), 100 * vals.to_numpy(), s=14, marker=style[-1],
                           facecolors="none", edgecolors=color, linewidths=0.8, alpha=0.8)
            if n > SEED_LINES_MAX:
                ax.errorbar(t["mark"], 100 * t[f"frac_gt_{thr}"],
                            yerr=[100 * (t[f"frac_gt_{thr}"] - t[f"frac_gt_{thr}_lo"]),
                                  100 * (t[f"frac_gt_{thr}_hi"] - t[f"frac_gt_{thr}"])],
                            fmt=style, color=color, capsize=3, lw=1.5,
                            label=f"{arm.label}: error > {thr} (mean of {n} seeds)")
            else:
                ax.plot(t["mark"], [100 * float(v.median()) for v in per_seed], style, color=color, lw=1.5,
                        ms=4, label=f"{arm.label}: error > {thr} (median of {_count(n, 'seed')})")
    if marks:
        pts = [(m, v) for m, v in PAPER_GT_02 if min(marks) <= m <= max(marks)]
        if pts:
            ax.scatter([m for m, _ in pts], [100 * v for _, v in pts], marker="x", color="k", s=30, zorder=5,
                       label="the paper's one run: error > 0.2")
    ax.set_yscale("symlog", linthresh=0.01)  # percent: linear below 0.01%, log above (the paper: 0.06-0.85%)
    ax.set_ylim(-0.002, 100)
    ax.set_xlabel("training episode")
    ax.set_ylabel("% of test trajectories (symlog)")
    ax.set_title("final error above a threshold (hollow: each seed)", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6)


def _failure_kinds_panel(ax, kinds: pd.DataFrame) -> None:
    """One bar per arm and seed at the arm's last mark: that seed's failures (> 0.4) by kind, as shares, its count
    above the bar (a seed whose every failure is one kind no longer hides the others' mix, as a pooled bar did)."""
    labels = [f"{textwrap.fill(r.arm, 14)}\nseed {r.seed}" for r in kinds.itertuples()]
    x = np.arange(len(kinds))
    bottom = np.zeros(len(kinds))
    for cls in FAILURE_CLASSES:
        share = kinds[cls].to_numpy() / kinds["failures"].to_numpy()
        ax.bar(x, 100 * share, bottom=100 * bottom, label=cls)
        bottom += share
    for xi, r in zip(x, kinds.itertuples(), strict=True):
        ax.text(xi, 101, f"{r.failures}/{r.trajectories}", ha="center", va="bottom", fontsize=6)
    ax.set_xticks(x, labels, fontsize=6)
    ax.set_ylim(0, 112)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)  # beside: no bar hidden
    marks = sorted(set(kinds["mark"]))
    ax.set_title(f"failures (> 0.4) by kind, each seed at episode {', '.join(map(str, marks))} (above: failures / "
                 "trajectories; seeds without failures left out)", fontsize=8, wrap=True)
    ax.set_ylabel("% of the seed's failures")


def stability_figure(pool: Pool, out: Path, arms: list[Arm]) -> tuple[list[Path], pd.DataFrame]:
    plt = _plot()
    table = stability_table(pool, arms)
    kinds = seed_failure_kinds(pool, arms)
    fails = kinds[kinds["failures"] > 0]
    panels = 1 + (not table.empty) + (not fails.empty)  # no empty panel: fractions once evaluated, kinds once failed
    fig, axes = plt.subplots(1, panels, figsize=(5.4 * panels, 4.2), squeeze=False)
    axes = axes[0]
    _curves_panel(axes[0], pool, arms, [], "stability")
    axes[0].set_title("return: training (solid), deterministic policy (dashed)", fontsize=9)
    if not table.empty:
        _fraction_panel(axes[1], table, arms)
    if len(fails):
        _failure_kinds_panel(axes[2], fails)
    _title(fig, f"stability: thin lines and hollow points are the seeds, bold their median (the mean and its 95% "
                f"t interval, clipped to returns <= 0 and fractions in [0, 1], above {SEED_LINES_MAX} seeds)"
                + ("; no evaluation yet, so no panel of failure fractions" if table.empty else
                   "" if len(fails) else "; no failure above 0.4 at the last mark, so no panel of failure kinds"),
           width=int(TITLE_WIDTH * panels / 3) + 40)
    table.to_csv(out / "stability.csv", index=False)
    return _save(fig, out, "stability"), table


GENERAL_FLOOR = 1e-4  # the log axes' left edge: smaller final errors are drawn in the first bin


def generalization_figure(pool: Pool, out: Path, arms: list[Arm]) -> list[Path]:
    """Histograms of the final |e_f| and |e_x| on the shifted distribution, log-spaced bins on a log axis (the
    thresholds 0.1 and 0.01 sit decades below the largest errors), one outline per arm, pooled over its seeds."""
    plt = _plot()
    frames = [arm_rows(pool.general, arm).assign(arm=arm.label) for arm in arms if not pool.general.empty]
    pi = pool.pi_eval[pool.pi_eval[names.DISTRIBUTION] == "shifted"] if not pool.pi_eval.empty else pool.pi_eval
    if not pi.empty:
        frames.append(pi.assign(arm=names.PI_SOURCE))
    frames = [f for f in frames if len(f)]
    data = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    rows = []
    for ax, col, tol, title in ((axes[0], names.FINAL_E_F, FORCE_TOL, "|e_f|"),
                                (axes[1], names.FINAL_E_X, POSITION_TOL, "|e_x|")):
        if data.empty:
            ax.text(0.5, 0.5, "no generalisation cells done", transform=ax.transAxes, ha="center")
            continue
        top = max(float(data[col].max()), tol * 10)
        edges = np.logspace(np.log10(GENERAL_FLOOR), np.log10(top * 1.05), 41)
        colours = arm_colours(data["arm"].unique()) | {names.PI_SOURCE: "k"}
        for arm_label, g in data.groupby("arm", sort=False):
            values = g[col].clip(lower=edges[0], upper=edges[-1])
            counts, _ = np.histogram(values, bins=edges)
            seeds = g["seed"].nunique() if arm_label != names.PI_SOURCE else 0
            above = float((g[col] > tol).mean())
            who = f"{_count(seeds, 'seed')}, " if seeds else "no training, "
            ax.hist(values, bins=edges, histtype="step", lw=1.6, color=colours[arm_label],
                    ls=":" if arm_label == names.PI_SOURCE else "-",
                    label=f"{arm_label} ({who}{len(g)} trajectories; {100 * above:.2g}% above {tol})")
            rows += [{"channel": title, "arm": arm_label, "bin_lo": lo, "bin_hi": hi, "count": int(c)}
                     for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True)]
        ax.axvline(tol, color="k", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"final {title} (mean of the last 5 steps)")
        ax.set_title(f"shifted distribution: {title}, threshold {tol} (dashed)", fontsize=9)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)  # under, not on
    axes[0].set_ylabel("trajectories (pooled over seeds)")
    _title(fig, "generalization: final errors of the episode-"
                f"{pool.scale.get('generalization_episode', '?')} policies on the shifted distribution, each arm "
                f"pooled over its seeds; log-spaced bins on log axes, errors below {GENERAL_FLOOR:g} counted in the "
                "first bin", width=120)
    pd.DataFrame(rows, columns=["channel", "arm", "bin_lo", "bin_hi", "count"]).to_csv(out / "generalization.csv",
                                                                                        index=False)
    return _save(fig, out, "generalization")


ARM_MARKERS = "osD^v<>p"


def audit_figure(pool: Pool, out: Path) -> tuple[list[Path], pd.DataFrame]:
    """Predicted (audit) against measured (rollouts) failure fraction, one point per seed and mark, train and
    shifted, the diagonal and its factor-2 band; symlog axes so that 0.01-1% is readable beside 100%. Points are
    hollow, each arm its own marker and size (the first arm largest), the PI baseline a hollow star drawn first,
    so that points at the same place (often (0, 0)) stay visible; the legend counts them."""
    plt = _plot()
    table = audit_table(pool)
    dists = [d for d in ("train", "shifted") if not table.empty and (table["distribution"] == d).any()] or ["train"]
    fig, axes = plt.subplots(1, len(dists), figsize=(5.5 * len(dists), 4.6), sharey=True, squeeze=False)
    axes = axes[0]  # one panel per distribution with points: no empty panel
    grid = np.concatenate([[0], np.logspace(-4, 0, 60)])
    arms = [a for a in dict.fromkeys(table["arm"])] if not table.empty else []
    arms = sorted(arms, key=lambda a: a != names.PI_SOURCE)  # PI first: underneath
    colours = arm_colours(arms) | {names.PI_SOURCE: "k"}
    for ax, dist in zip(axes, dists, strict=True):
        t = table[table["distribution"] == dist] if not table.empty else table
        ax.plot(grid, grid, "k-", lw=0.8, label="measured = predicted")
        ax.fill_between(grid, grid / AUDIT_FACTOR, np.minimum(grid * AUDIT_FACTOR, 1), color="k", alpha=0.07,
                        label=f"agree: within a factor {AUDIT_FACTOR:g} (or the 95% intervals, bars, overlap)")
        for i, arm in enumerate(arms):
            g = t[t["arm"] == arm] if not t.empty else t
            if g.empty:
                continue
            at_zero = int(((g["predicted"] == 0) & (g["frac_gt_0.2"] == 0)).sum())
            style = ({"marker": "*", "edgecolors": "k", "s": 260} if arm == names.PI_SOURCE else
                     {"marker": ARM_MARKERS[i % len(ARM_MARKERS)], "edgecolors": colours[arm],
                      "s": max(30, 110 - 35 * i)})
            ax.errorbar(g["predicted"], g["frac_gt_0.2"], fmt="none", ecolor=colours[arm], elinewidth=0.6, alpha=0.5,
                        xerr=[g["predicted"] - g["predicted_lo"], g["predicted_hi"] - g["predicted"]],
                        yerr=[g["frac_gt_0.2"] - g["frac_gt_0.2_lo"], g["frac_gt_0.2_hi"] - g["frac_gt_0.2"]])  # 95%
            ax.scatter(g["predicted"], g["frac_gt_0.2"], facecolors="none", linewidths=1.1, zorder=2 + i,
                       label=f"{arm} ({_count(len(g), 'point')}" + (f", {at_zero} at (0, 0))" if at_zero else ")"),
                       **style)
        for scale in (ax.set_xscale, ax.set_yscale):
            scale("symlog", linthresh=1e-3)
        ax.set_xlim(-1e-4, 1.05)
        ax.set_ylim(-1e-4, 1.05)
        new = t[t["rule"] == EQUILIBRIUM_RULE] if len(t) else t  # the rows compared at 0.4 too
        agree = (f"{t['agree_0.2'].mean():.0%} of {_count(len(t), 'point')} agree at 0.2"
                 + (f", {new['agree'].mean():.0%} of {len(new)} at 0.2 and 0.4" if len(new) else "")
                 ) if len(t) else "no points"
        ax.set_title(f"{dist} distribution: {agree}", fontsize=9)
        older = len(t) and not len(new)  # only audits written before pred_gt_*
        ax.set_xlabel("audit: eq_unstable + eq_missing of its draws (audits before pred_gt_*)" if older
                      else "audit: predicted fraction > 0.2 of its draws (pred_gt_0.2" + (
                          "; eq_unstable + eq_missing for an older audit)" if len(new) < len(t) else ")"), fontsize=8)
        ax.legend(fontsize=6, loc="upper left")
    axes[0].set_ylabel("rollouts: fraction with final error > 0.2")
    _title(fig, "The stability audit (equilibria and Jacobians, no rollout) against the test rollouts, one point "
                "per seed and mark "
                "(symlog axes, linear below 0.1%)", width=60 * len(dists))
    table.to_csv(out / AUDIT_CSV, index=False)
    confusion_table(pool).to_csv(out / CONFUSION_CSV, index=False)  # the same audit, trajectory by trajectory
    return _save(fig, out, "audit"), table


# ------------------------------------------------------------------------------------------------ the policies' knobs
KNOB_PANELS = (("kp_x", "kp_x = du_x/de_x"), ("ki_x", "ki_x = du_x/dsigma_x"), ("kp_f", "kp_f = du_z/de_f"),
               ("ki_f", "ki_f = du_z/dsigma_f"), ("u0_x", "u0_x = u_x(0, 0)"), ("u0_z", "u0_z = u_z(0, 0)"),
               ("std_x", "exploration std (x)"), ("std_z", "exploration std (z)"), ("m_x", "C-PPO knob m_x"),
               ("m_f", "C-PPO knob m_f"))


def knobs_figure(pool: Pool, out: Path, arms: list[Arm]) -> list[Path]:
    """The stability arms' policies read as controllers at every checkpoint: each seed thin, the mean bold."""
    if pool.knobs.empty:
        return []
    plt = _plot()
    table = knobs_table(pool, arms)
    fig, axes = plt.subplots(2, 5, figsize=(17, 6.2), sharex=True)
    colours = arm_colours(a.label for a in arms)
    for ax, (knob, title) in zip(axes.ravel(), KNOB_PANELS, strict=True):
        for arm in arms:
            color = colours[arm.label]
            k = arm_rows(pool.knobs, arm)
            k = k[k["knob"] == knob]
            if k.empty:
                continue
            for _, g in k.groupby("seed"):
                g = g.sort_values("episode")
                ax.plot(g["episode"], g["value"], color=color, lw=0.7, alpha=0.5)
            m = k.groupby("episode")["value"].agg(_centre)
            n = k["seed"].nunique()
            ax.plot(m.index, m.to_numpy(), color=color, lw=2, marker="o", ms=3,
                    label=f"{arm.label} ({'median' if n <= SEED_LINES_MAX else 'mean'} of {_count(n, 'seed')})")
        ax.set_title(title, fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("training episode (checkpoint)")
    _title(fig, "The policies as controllers at the goal (e = 0, sigma = 0), per checkpoint: thin each seed, bold "
                f"their median (the mean above {SEED_LINES_MAX} seeds); peglab knobs", width=170)
    table.to_csv(out / KNOBS_CSV, index=False)
    return _save(fig, out, "knobs_stability")
