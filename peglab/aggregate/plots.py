"""The figures of a sweep's report (matplotlib, PNG and PDF), each with the CSV of what it draws.

The house rules for a figure a reviewer reads: with at most `SEED_LINES_MAX` seeds, each seed is drawn (a thin
line or a point) with their median bold, and no interval; with more, the mean bold with its 95% t interval,
clipped to what the quantity can take (returns <= 0, fractions in [0, 1]) and the clip said in the title. Panels
without data are not drawn; thresholds that span decades get log axes; legends count in words that read
("1 point"); markers are hollow and layered so that none hides another.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from peglab import names
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.tables import (
    AUDIT_CSV,
    AUDIT_FACTOR,
    AUDIT_FLOOR,
    CURVE_COLUMNS,
    FAILURE_CLASSES,
    FORCE_TOL,
    KNOBS_CSV,
    POSITION_TOL,
    arm_rows,
    audit_table,
    binned_curve,
    deterministic_returns,
    estimate,
    knobs_table,
    seed_curves,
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


def _curves_panel(ax, pool: Pool, arms: list[Arm], rows: list[dict], experiment: str) -> None:
    """Per arm: each seed's training return as a thin line and the mean over seeds bold with its interval; the
    deterministic policy's return at each mark the same way, dashed with markers (each seed's thin)."""
    for i, arm in enumerate(arms):
        c = binned_curve(pool, arm)
        if c.empty:
            continue
        color = f"C{i}"
        n = int(c["n"].max())
        for _, g in seed_curves(pool, arm).groupby("seed"):
            ax.plot(g["episode"], g["value"], color=color, lw=0.6, alpha=0.45)
        ax.plot(c["episode"], c["mean"], color=color, lw=2, label=f"{arm.label} training (n={n})")
        ax.fill_between(c["episode"], c["lo"], c["hi"], color=color, alpha=0.15)
        rows += [{"experiment": experiment, "arm": arm.label, "algo": arm.algo, "actor": arm.actor,
                  "critic": arm.critic, "kind": "training", **r} for r in c.to_dict("records")]
        det = deterministic_returns(pool, arm)
        if det.empty:
            continue
        for _, g in det.groupby("seed"):
            ax.plot(g["mark"], g["value"], color=color, ls="--", lw=0.6, marker=".", ms=3, alpha=0.45)
        for mark, g in det.groupby("mark"):
            e = estimate(g["value"])
            rows.append({"experiment": experiment, "arm": arm.label, "algo": arm.algo, "actor": arm.actor,
                         "critic": arm.critic, "kind": "deterministic", "episode": mark, "mean": e.value,
                         "lo": e.lo, "hi": e.hi, "n": e.n})
        means = det.groupby("mark")["value"].mean()
        ax.plot(means.index, means.to_numpy(), color=color, ls="--", lw=2, marker="o", ms=4,
                label=f"{arm.label} deterministic")
    ax.set_xlabel("training episode")
    ax.set_ylabel("return per episode (4000 steps)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6)
    else:
        ax.text(0.5, 0.5, "no cells done", transform=ax.transAxes, ha="center")


def curves_figure(pool: Pool, out: Path, experiment: str, panels: dict[str, list[Arm]]) -> list[Path]:
    plt = _plot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False, sharey=True)
    rows: list[dict] = []
    for ax, (title, arms) in zip(axes[0], panels.items(), strict=True):
        _curves_panel(ax, pool, arms, rows, experiment)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{experiment}: return per episode, training (solid) and deterministic policy at the marks "
                 "(dashed); thin: each seed, bold: mean (95% t interval over seeds)", fontsize=9)
    pd.DataFrame(rows, columns=CURVE_COLUMNS).to_csv(out / f"{experiment}.csv", index=False)
    return _save(fig, out, experiment)


def stability_figure(pool: Pool, out: Path, arms: list[Arm]) -> tuple[list[Path], pd.DataFrame]:
    plt = _plot()
    table = stability_table(pool, arms)
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    _curves_panel(axes[0], pool, arms, [], "stability")
    axes[0].set_title("return: training (solid), deterministic (dashed)", fontsize=9)
    for i, arm in enumerate(arms):
        t = table[table["arm"] == arm.label] if not table.empty else table
        if t.empty:
            continue
        for thr, style, dx in ((0.4, "-o", -0.01), (0.2, "--s", 0.01)):
            axes[1].errorbar(t["mark"], 100 * t[f"frac_gt_{thr}"],
                             yerr=[100 * (t[f"frac_gt_{thr}"] - t[f"frac_gt_{thr}_lo"]),
                                   100 * (t[f"frac_gt_{thr}_hi"] - t[f"frac_gt_{thr}"])],
                             fmt=style, color=f"C{i}", capsize=3, lw=1.5, label=f"{arm.label}: error > {thr}")
            for mark, text in zip(t["mark"], t[f"frac_gt_{thr}_per_seed"], strict=True):
                vals = seeds_of(text)  # each seed's fraction, nudged sideways off the mean's marker
                axes[1].scatter(np.full(len(vals), mark * (1 + dx)), 100 * vals.to_numpy(), s=9,
                                color=f"C{i}", marker=style[-1], alpha=0.5, linewidths=0)
    axes[1].set_yscale("symlog", linthresh=0.01)  # percent: linear below 0.01%, log above (the paper: 0.06-0.85%)
    axes[1].set_ylim(-0.002, 100)
    axes[1].set_xlabel("training episode")
    axes[1].set_ylabel("% of test trajectories")
    axes[1].set_title("final error above threshold (dots: seeds)", fontsize=9)
    if axes[1].get_legend_handles_labels()[0]:
        axes[1].legend(fontsize=7)
    fails = table[table["failures_gt_0.4"] > 0] if not table.empty else table
    if not fails.empty:
        labels = [f"{r.algo}\n{r.mark}" for r in fails.itertuples()]
        bottom = np.zeros(len(fails))
        for cls in FAILURE_CLASSES:
            share = fails[cls].to_numpy() / fails["failures_gt_0.4"].to_numpy()
            axes[2].bar(labels, 100 * share, bottom=100 * bottom, label=cls)
            bottom += share
        axes[2].legend(fontsize=7)
    axes[2].set_title("failures (> 0.4) by kind, pooled over seeds", fontsize=9)
    axes[2].set_ylabel("% of failures")
    table.to_csv(out / "stability.csv", index=False)
    return _save(fig, out, "stability"), table


def generalization_figure(pool: Pool, out: Path, arms: list[Arm]) -> list[Path]:
    plt = _plot()
    frames = [arm_rows(pool.general, arm).assign(arm=arm.label) for arm in arms if not pool.general.empty]
    pi = pool.pi_eval[pool.pi_eval[names.DISTRIBUTION] == "shifted"] if not pool.pi_eval.empty else pool.pi_eval
    if not pi.empty:
        frames.append(pi.assign(arm="pi"))
    data = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    rows = []
    for ax, col, tol, title in ((axes[0], names.FINAL_E_F, FORCE_TOL, "|e_f|"),
                                (axes[1], names.FINAL_E_X, POSITION_TOL, "|e_x|")):
        if data.empty:
            continue
        top = max(float(data[col].max()), tol * 10)
        edges = np.linspace(0, top, 41)
        for arm_label, g in data.groupby("arm", sort=False):
            counts, _ = np.histogram(g[col].clip(upper=top), bins=edges)
            ax.hist(g[col].clip(upper=top), bins=edges, alpha=0.5, label=f"{arm_label} (N={len(g)})")
            rows += [{"channel": title, "arm": arm_label, "bin_lo": lo, "bin_hi": hi, "count": int(c)}
                     for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True)]
        ax.axvline(tol, color="k", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel(f"final {title} (mean of the last 5 steps)")
        ax.set_title(f"shifted distribution: {title}, threshold {tol}", fontsize=9)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("trajectories (pooled over seeds)")
    pd.DataFrame(rows, columns=["channel", "arm", "bin_lo", "bin_hi", "count"]).to_csv(out / "generalization.csv",
                                                                                        index=False)
    return _save(fig, out, "generalization")


def audit_figure(pool: Pool, out: Path) -> tuple[list[Path], pd.DataFrame]:
    """Predicted (audit) against measured (rollouts) failure fraction, one point per seed and mark, train and
    shifted, the diagonal and its factor-2 band; symlog axes so that 0.01-1% is readable beside 100%."""
    plt = _plot()
    table = audit_table(pool)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    grid = np.concatenate([[0], np.logspace(-4, 0, 60)])
    for ax, dist in zip(axes, ("train", "shifted"), strict=True):
        t = table[table["distribution"] == dist] if not table.empty else table
        ax.plot(grid, grid, "k-", lw=0.8, label="measured = predicted")
        ax.fill_between(grid, grid / AUDIT_FACTOR, np.minimum(grid * AUDIT_FACTOR, 1), color="k", alpha=0.07,
                        label=f"agree: within a factor {AUDIT_FACTOR:g}")
        ax.add_patch(plt.Rectangle((-1e-4, -1e-4), AUDIT_FLOOR + 1e-4, AUDIT_FLOOR + 1e-4, color="g", alpha=0.08,
                                   label=f"agree: both below {AUDIT_FLOOR:.1%}"))
        for i, (arm, g) in enumerate(t.groupby("arm", sort=False) if not t.empty else []):
            style = {"marker": "*", "color": "k", "s": 80} if arm == "pi" else {
                "marker": "osD^v<>"[i // 10 % 7], "color": f"C{i % 10}", "s": 18}
            ax.scatter(g["predicted"], g["frac_gt_0.2"], alpha=0.75, label=f"{arm} ({len(g)} points)", **style)
        for scale in (ax.set_xscale, ax.set_yscale):
            scale("symlog", linthresh=1e-3)
        ax.set_xlim(-1e-4, 1.05)
        ax.set_ylim(-1e-4, 1.05)
        agree = f"{t['agree'].mean():.0%} of {len(t)} points agree" if len(t) else "no points"
        ax.set_title(f"{dist} distribution: {agree}", fontsize=9)
        ax.set_xlabel("audit: eq_unstable + eq_missing (fraction of draws)")
        ax.legend(fontsize=6, loc="upper left")
    axes[0].set_ylabel("rollouts: fraction with final error > 0.2")
    fig.suptitle("The stability audit (Jacobians only) against the test rollouts (symlog axes, linear below 0.1%)",
                 fontsize=10)
    table.to_csv(out / AUDIT_CSV, index=False)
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
    for ax, (knob, title) in zip(axes.ravel(), KNOB_PANELS, strict=True):
        for i, arm in enumerate(arms):
            k = arm_rows(pool.knobs, arm)
            k = k[k["knob"] == knob]
            if k.empty:
                continue
            for _, g in k.groupby("seed"):
                g = g.sort_values("episode")
                ax.plot(g["episode"], g["value"], color=f"C{i}", lw=0.7, alpha=0.5)
            m = k.groupby("episode")["value"].mean()
            ax.plot(m.index, m.to_numpy(), color=f"C{i}", lw=2, marker="o", ms=3, label=arm.label)
        ax.set_title(title, fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("training episode (checkpoint)")
    fig.suptitle("The policies as controllers at the goal (e = 0, sigma = 0), per checkpoint: thin each seed, bold "
                 "the mean (peglab knobs)", fontsize=10)
    table.to_csv(out / KNOBS_CSV, index=False)
    return _save(fig, out, "knobs_stability")
