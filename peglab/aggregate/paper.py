"""The paper's four experiments from a sweep folder: figures (PNG, PDF), the CSV behind each, and report.md.

Statistics (SPEC §4): a cell's number is computed from its own trajectories/episodes; across seeds the mean gets
a 95% Student-t interval and n (`stats.seed_mean`; why t: its docstring), the per-seed values beside it in the
CSVs; a fraction within one run (the PI baseline) gets a Wilson interval. Trajectories are never treated as if
they were runs. Learning curves are binned into `CURVE_BINS` bins of training episodes per cell before averaging
over seeds.

Each claim of SPEC §5 has the paper's number, ours (mean [95% interval] (n seeds)), the episode ours was measured
at, and a verdict:
`reproduced` / `not reproduced` by the criterion written next to it, or `not run at this scale` when the scale's
training budget is below the episode the paper reports the claim at (ours is still shown, at our last mark), or
`no data` when its cells are missing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from peglab import names
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.stats import Estimate, per_seed_text, seed_fractions, seed_mean, wilson
from peglab.identity import label

CURVE_BINS = 20
FINAL_SHARE = 0.1  # a cell's final return: the mean training return over its last 10% of episodes
FORCE_TOL, POSITION_TOL = 0.1, 0.01  # the generalisation test's thresholds (SPEC §4)
REPRODUCED, NOT_REPRODUCED, NOT_RUN, NO_DATA = "reproduced", "not reproduced", "not run at this scale", "no data"
FAILURE_CLASSES = ("oscillating", "drifting", "stuck")  # peglab.failures.CLASSES (torch-free copy for the aggregator)
CURVE_COLUMNS = ["experiment", "arm", "algo", "actor", "critic", "kind", "episode", "mean", "lo", "hi", "n"]
STABILITY_COLUMNS = ["algo", "arm", "mark", "frac_gt_0.4", "frac_gt_0.4_lo", "frac_gt_0.4_hi", "n", "frac_gt_0.2",
                     "frac_gt_0.2_lo", "frac_gt_0.2_hi", "eval_return", "eval_return_lo", "eval_return_hi",
                     "failures_gt_0.4", "trajectories", *FAILURE_CLASSES, "frac_gt_0.4_per_seed",
                     "frac_gt_0.2_per_seed", "eval_return_per_seed"]
REPORT_FILE = "report.md"
CLAIMS_FILE = "claims.csv"


@dataclass
class Claim:
    experiment: str
    claim: str
    paper: str
    ours: str
    verdict: str
    criterion: str
    value: float = math.nan  # ours as numbers (NaN where ours is a text, e.g. a ratio list or failure counts)
    lo: float = math.nan
    hi: float = math.nan
    n: int = 0  # seeds (an interval over seeds), failures or widths: what the verdict rests on
    per_seed: str = ""  # the per-seed values behind `value`, seed:value;... (empty where ours is not per seed)
    episode: int = 0  # the training episode ours was measured at (a final return: the last episodes up to this)


def _pct(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.3g}%"


def _verdict(ok: bool | None, needs_episodes: int, episodes: int, n: int) -> str:
    if episodes < needs_episodes:
        return NOT_RUN
    if n == 0 or ok is None:
        return NO_DATA
    return REPRODUCED if ok else NOT_REPRODUCED


def _within_factor(value: float, target: float, factor: float) -> bool:
    return value * target > 0 and 1 / factor <= value / target <= factor


# ------------------------------------------------------------------------------------------------ per-cell numbers
def final_returns(pool: Pool, arm: Arm) -> pd.Series:
    """Per seed: the mean training return over the cell's last FINAL_SHARE of episodes."""
    cu = _arm(pool.curve, arm)
    if cu.empty:
        return pd.Series(dtype=float)
    out = {}
    for seed, g in cu.groupby("seed"):
        v = g.sort_values("episodes")["value"].to_numpy(float)
        out[seed] = v[-max(1, int(len(v) * FINAL_SHARE)):].mean()
    return pd.Series(out)


def binned_curve(pool: Pool, arm: Arm) -> pd.DataFrame:
    """Training return binned per cell (`seed_curves`), then mean [Student-t interval] over seeds, per bin."""
    per_seed = seed_curves(pool, arm)
    rows = []
    for episode, g in per_seed.groupby("episode"):
        est = seed_mean(g["value"].to_numpy())
        rows.append({"episode": episode, "mean": est.value, "lo": est.lo, "hi": est.hi, "n": est.n})
    return pd.DataFrame(rows, columns=["episode", "mean", "lo", "hi", "n"])


def _arm(df: pd.DataFrame, arm: Arm) -> pd.DataFrame:
    if df.empty:
        return df
    return df[(df["algo"] == arm.algo) & (df["actor"] == arm.actor) & (df["critic"] == arm.critic)
              & (df["variant"] == arm.variant)]


def seed_fraction(df: pd.DataFrame, flag: Callable[[pd.DataFrame], pd.Series]) -> pd.Series:
    """Per seed: the fraction of that cell's trajectories where `flag` holds (`stats.seed_fractions`)."""
    if df.empty:
        return pd.Series(dtype=float)
    return seed_fractions(df.assign(_flag=flag(df)), seed_col="seed", flag_col="_flag")


def _est(values: pd.Series, fraction: bool = False) -> Estimate:
    """Mean over seeds with its Student-t interval (a fraction's clipped to [0, 1])."""
    return seed_mean(values.to_numpy(float), bounds=(0.0, 1.0) if fraction else None)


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


def seed_curves(pool: Pool, arm: Arm) -> pd.DataFrame:
    """Each seed's training return, binned as `binned_curve` bins it: columns seed, episode, value."""
    cu = _arm(pool.curve, arm)
    episodes = int(pool.scale.get("episodes", 0))
    if cu.empty or episodes <= 0:
        return pd.DataFrame(columns=["seed", "episode", "value"])
    edges = np.linspace(0, episodes, CURVE_BINS + 1)
    cu = cu.assign(bin=np.clip(np.searchsorted(edges, cu["episodes"], side="left") - 1, 0, CURVE_BINS - 1))
    per_seed = cu.groupby(["seed", "bin"])["value"].mean().reset_index()
    return per_seed.assign(episode=edges[per_seed["bin"].to_numpy() + 1])[["seed", "episode", "value"]]


def deterministic_returns(pool: Pool, arm: Arm) -> pd.DataFrame:
    """Each seed's deterministic return at each evaluation mark (train distribution, first train_horizon steps:
    the same horizon as a training episode): columns seed, mark, value."""
    ev = _arm(pool.eval, arm)
    if ev.empty:
        return pd.DataFrame(columns=["seed", "mark", "value"])
    ev = ev[ev[names.DISTRIBUTION] == "train"]
    out = ev.groupby(["seed", names.EVAL_MARK])[names.RETURN_TRAIN_HORIZON].mean().reset_index()
    return out.rename(columns={names.EVAL_MARK: "mark", names.RETURN_TRAIN_HORIZON: "value"})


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
            e = _est(g["value"])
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


def stability_table(pool: Pool, arms: list[Arm]) -> pd.DataFrame:
    """Per arm and mark: fractions with final error > 0.4 / > 0.2 (mean over seeds, and each seed's), the
    deterministic return (over the first train_horizon steps, comparable to a training episode's), and the failure
    classes of the > 0.4 failures (pooled counts: shares of a class among failures)."""
    rows = []
    ev = pool.eval[pool.eval[names.DISTRIBUTION] == "train"] if not pool.eval.empty else pool.eval
    for arm in arms:
        a = _arm(ev, arm)
        for mark, g in (a.groupby(names.EVAL_MARK) if not a.empty else []):
            row = {"algo": arm.algo, "arm": arm.label, "mark": int(mark)}
            for thr in (0.4, 0.2):
                v = seed_fraction(g, lambda d, t=thr: d[names.FINAL_ERROR] > t)
                e = _est(v, fraction=True)
                row |= {f"frac_gt_{thr}": e.value, f"frac_gt_{thr}_lo": e.lo, f"frac_gt_{thr}_hi": e.hi, "n": e.n,
                        f"frac_gt_{thr}_per_seed": per_seed_text(v)}
            v = g.groupby("seed")[names.RETURN_TRAIN_HORIZON].mean()
            ret = _est(v)
            row |= {"eval_return": ret.value, "eval_return_lo": ret.lo, "eval_return_hi": ret.hi,
                    "eval_return_per_seed": per_seed_text(v)}
            failed = g[g[names.FINAL_ERROR] > 0.4]
            row["failures_gt_0.4"] = len(failed)
            row["trajectories"] = len(g)
            for cls in FAILURE_CLASSES:
                row[cls] = int((failed[names.FAILURE_CLASS] == cls).sum()) if len(failed) else 0
            rows.append(row)
    return pd.DataFrame(rows, columns=STABILITY_COLUMNS)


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
                vals = _seeds_of(text)  # each seed's fraction, nudged sideways off the mean's marker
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
    frames = [_arm(pool.general, arm).assign(arm=arm.label) for arm in arms if not pool.general.empty]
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


# ------------------------------------------------------------------------------------------------ the audit
AUDIT_TABLE_COLUMNS = ["source", "arm", "algo", "actor", "critic", "seed", "mark", "distribution", "eq_unstable",
                       "eq_missing", "predicted", "audit_n", "frac_gt_0.2", "frac_gt_0.2_lo", "frac_gt_0.2_hi",
                       "frac_gt_0.4", "trajectories", "agree"]
AUDIT_FACTOR, AUDIT_FLOOR, AUDIT_SHARE = 2.0, 0.005, 0.8
AUDIT_CSV = "audit_vs_rollouts.csv"  # in the report folder (a cell's own audit.csv is what it is built from)
AUDIT_CRITERION = (f">= {AUDIT_SHARE:.0%} of the (seed, mark, distribution) points agree: the rollouts' fraction "
                   f"with error > 0.2 within a factor {AUDIT_FACTOR:g} of the audit's eq_unstable + eq_missing, or "
                   f"both below {AUDIT_FLOOR:.1%}")


def _agrees(predicted: float, measured: float) -> bool:
    """AUDIT_CRITERION for one point. Design §8.4 sets "predicted unstable or no equilibrium" beside "simulated
    error > 0.2": an unstable goal cannot be settled at, and a missing equilibrium leaves a steady error whose size
    the audit does not know (often between 0.2 and 0.4), so the stricter threshold is the one to compare."""
    if predicted < AUDIT_FLOOR and measured < AUDIT_FLOOR:
        return True
    return predicted > 0 and measured > 0 and 1 / AUDIT_FACTOR <= measured / predicted <= AUDIT_FACTOR


def audit_table(pool: Pool) -> pd.DataFrame:
    """Per cell, mark and distribution that has both: the audit's predicted unstable fraction (eq_unstable +
    eq_missing over audit.samples draws) beside the rollouts' failure fractions on the same distribution (other
    draws of it: fractions compare, trajectories do not), with a Wilson interval over the rollouts."""
    if pool.audit.empty:
        return pd.DataFrame(columns=AUDIT_TABLE_COLUMNS)
    rollouts = {"training": pool.eval, "generalization": pool.general, "pi": pool.pi_eval}
    keys = ["algo", "actor", "critic", "variant", "seed", names.EVAL_MARK, names.DISTRIBUTION]
    rows = []
    for source, ev in rollouts.items():
        au = pool.audit[pool.audit["source"] == source]
        if au.empty or ev.empty:
            continue
        wide = au.pivot_table(index=keys, columns="metric", values="value", aggfunc="last")
        counts = au[au["metric"] == "eq_unstable"].set_index(keys)["n"]
        for key, g in ev.groupby(keys):
            if key not in wide.index:
                continue
            algo, actor, critic, variant, seed, mark, dist = key
            a = wide.loc[key]
            w = wilson(int((g[names.FINAL_ERROR] > 0.2).sum()), len(g))
            pred = float(a["eq_unstable"]) + float(a["eq_missing"])
            arm = Arm(algo, int(actor), int(critic), variant)
            rows.append({"source": source, "arm": "pi" if source == "pi" else arm.label, "algo": algo,
                         "actor": int(actor), "critic": int(critic), "seed": seed, "mark": int(mark),
                         "distribution": dist, "eq_unstable": float(a["eq_unstable"]),
                         "eq_missing": float(a["eq_missing"]), "predicted": pred, "audit_n": int(counts.loc[key]),
                         "frac_gt_0.2": w.value, "frac_gt_0.2_lo": w.lo, "frac_gt_0.2_hi": w.hi,
                         "frac_gt_0.4": float((g[names.FINAL_ERROR] > 0.4).mean()), "trajectories": len(g),
                         "agree": _agrees(pred, w.value)})
    return pd.DataFrame(rows, columns=AUDIT_TABLE_COLUMNS)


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


def audit_summary(table: pd.DataFrame) -> list[dict]:
    """The audit table per (source, arm, distribution): points, share agreeing, mean predicted and measured."""
    rows = []
    for (source, arm, dist), g in (table.groupby(["source", "arm", "distribution"], sort=False)
                                   if not table.empty else []):
        rows.append({"rollouts from": source, "arm": arm, "distribution": dist,
                     "points (seed x mark)": len(g), "agree": f"{g['agree'].mean():.0%}",
                     "predicted: eq_unstable + eq_missing": f"{_pct(g['eq_unstable'].mean())} + "
                                                           f"{_pct(g['eq_missing'].mean())}",
                     "measured: error > 0.2": _pct(g["frac_gt_0.2"].mean()),
                     "error > 0.4": _pct(g["frac_gt_0.4"].mean()),
                     "marks": ", ".join(str(m) for m in sorted(g["mark"].unique()))})
    return rows


def audit_claims(pool: Pool) -> list[Claim]:
    """'The audit predicts the rollouts' failures', for the trained policies and for the PI baseline."""
    table = audit_table(pool)
    episodes = int(pool.scale.get("episodes", 0))
    out = []
    for source_pick, text in ((lambda t: t["source"] != "pi", "trained policies"), (lambda t: t["source"] == "pi",
                                                                                    "the PI baseline")):
        t = table[source_pick(table)] if not table.empty else table
        n = len(t)
        share = float(t["agree"].mean()) if n else math.nan
        pick = t[~t["agree"].astype(bool)] if n and not t["agree"].all() else t  # the worst of those that disagree
        worst = pick.loc[(pick["frac_gt_0.2"] - pick["predicted"]).abs().idxmax()] if n else None
        which = " of those that do not" if len(pick) < n else ""
        ours = (f"{share:.0%} of {n} points agree (train {int((t['distribution'] == 'train').sum())}, shifted "
                f"{int((t['distribution'] == 'shifted').sum())}); largest gap{which}: {worst['arm']} seed "
                f"{worst['seed']} at {worst['mark']} ({worst['distribution']}): predicted "
                f"{_pct(worst['predicted'])}, measured {_pct(worst['frac_gt_0.2'])}" if n else "no audited evaluation")
        verdict = NO_DATA if not n else REPRODUCED if share >= AUDIT_SHARE else NOT_REPRODUCED
        out.append(Claim("audit", f"the audit predicts the rollouts' failures ({text})",
                         "design §8.4: 0.150 predicted, 0.135 measured", ours, verdict, AUDIT_CRITERION,
                         share, math.nan, math.nan, n, "", int(t["mark"].max()) if n else episodes))
    return out


# ------------------------------------------------------------------------------------------------ the policies' knobs
KNOB_PANELS = (("kp_x", "kp_x = du_x/de_x"), ("ki_x", "ki_x = du_x/dsigma_x"), ("kp_f", "kp_f = du_z/de_f"),
               ("ki_f", "ki_f = du_z/dsigma_f"), ("u0_x", "u0_x = u_x(0, 0)"), ("u0_z", "u0_z = u_z(0, 0)"),
               ("std_x", "exploration std (x)"), ("std_z", "exploration std (z)"), ("m_x", "C-PPO knob m_x"),
               ("m_f", "C-PPO knob m_f"))
KNOBS_CSV = "knobs_stability.csv"


def knobs_table(pool: Pool, arms: list[Arm]) -> pd.DataFrame:
    """Per arm, checkpoint episode and knob: the mean over seeds and each seed's value (`peglab knobs`), beside
    the training return around that episode and the deterministic return where the episode is an eval mark."""
    if pool.knobs.empty:
        return pd.DataFrame(columns=["arm", "episode", "knob", "mean", "per_seed"])
    rows = []
    for arm in arms:
        k = _arm(pool.knobs, arm)
        for (episode, knob), g in k.groupby(["episode", "knob"]):
            v = g.set_index("seed")["value"].sort_index()
            rows.append({"arm": arm.label, "episode": int(episode), "knob": knob, "mean": float(v.mean()),
                         "per_seed": per_seed_text(v)})
    return pd.DataFrame(rows, columns=["arm", "episode", "knob", "mean", "per_seed"])


def knobs_figure(pool: Pool, out: Path, arms: list[Arm]) -> list[Path]:
    """The stability arms' policies read as controllers at every checkpoint: each seed thin, the mean bold."""
    if pool.knobs.empty:
        return []
    plt = _plot()
    table = knobs_table(pool, arms)
    fig, axes = plt.subplots(2, 5, figsize=(17, 6.2), sharex=True)
    for ax, (knob, title) in zip(axes.ravel(), KNOB_PANELS, strict=True):
        for i, arm in enumerate(arms):
            k = _arm(pool.knobs, arm)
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


def knobs_rows(pool: Pool, arms: list[Arm]) -> list[dict]:
    """The report's knob table: per arm and checkpoint, the mean over seeds of each knob, with the training
    return of the episodes just before it and the deterministic return where it is an eval mark."""
    table = knobs_table(pool, arms)
    if table.empty:
        return []
    rows = []
    for arm in arms:
        t = table[table["arm"] == arm.label]
        det = deterministic_returns(pool, arm).groupby("mark")["value"].mean()
        cu = _arm(pool.curve, arm)
        for episode, g in t.groupby("episode"):
            near = cu[(cu["episodes"] > episode - 100) & (cu["episodes"] <= episode)] if not cu.empty else cu
            row = {"arm": arm.label, "episode": episode,
                   "training return (100 ep. before)": f"{near['value'].mean():.4g}" if len(near) else "",
                   "deterministic return": f"{det[episode]:.4g}" if episode in det.index else ""}
            row |= {knob: f"{v:.3g}" for knob, v in g.set_index("knob")["mean"].items()}
            rows.append(row)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return [{k: r.get(k, "") for k in keys} for r in rows]


# ------------------------------------------------------------------------------------------------ claims
def claims(pool: Pool) -> list[Claim]:
    """The claims of SPEC §5, once per variant (each prefixed with its variant where the folder has several)."""
    return [dataclasses.replace(c, claim=f"[{v}] {c.claim}") if v and f"[{v}]" not in c.claim else c
            for v in pool.variants for c in _claims(pool.only(v))]


def _claims(pool: Pool) -> list[Claim]:
    (variant,) = pool.variants
    episodes = int(pool.scale.get("episodes", 0))
    marks = list(pool.scale.get("eval_marks", []))
    out: list[Claim] = []

    def add(exp, claim, paper, ours, ok, needs, n, criterion, episode, percent=False, seeds=None):
        """`ours`: an Estimate (its numbers go to the value/lo/hi/n columns too) or a text; `seeds`: the per-seed
        values behind it; `episode`: where ours was measured."""
        verdict = _verdict(ok, needs, episodes, n)
        per_seed = per_seed_text(seeds) if seeds is not None and len(seeds) else ""
        if isinstance(ours, Estimate):
            out.append(Claim(exp, claim, paper, ours.format(percent=percent), verdict, criterion,
                             float(ours.value), float(ours.lo), float(ours.hi), int(ours.n), per_seed, int(episode)))
        else:
            out.append(Claim(exp, claim, paper, ours, verdict, criterion, n=int(n), per_seed=per_seed,
                             episode=int(episode)))

    # terminal_constraint: -1000 without the integral, -100 with it, similar for all widths
    tc = pool.arms("terminal_constraint")
    per_seed = {arm: final_returns(pool, arm) for arm in tc}
    finals = {arm: _est(v) for arm, v in per_seed.items()}
    for arm in tc:
        target = -1000.0 if arm.algo == "ppo" else -100.0
        e = finals[arm]
        add("terminal_constraint", f"{arm.label}: final training return", f"~{target:.0f}", e,
            _within_factor(e.value, target, 2) if e.n else None, 9000, e.n, "within a factor 2 of the paper's",
            episodes, seeds=per_seed[arm])
    ppo_tc = [finals[a] for a in tc if a.algo == "ppo_tc" and finals[a].n]
    if ppo_tc:
        vals = [e.value for e in ppo_tc]
        spread = max(vals) / min(vals) if min(vals) < 0 and max(vals) < 0 else math.inf
        add("terminal_constraint", "ppo_tc: similar return at 3x16, 3x32, 3x64", "similar",
            f"{min(vals):.3g} .. {max(vals):.3g}", 1 / 2 <= spread <= 2, 9000, len(vals), "widths within a factor 2",
            episodes)
    ratios = []
    for w in sorted({a.actor for a in tc}):
        a, b = finals.get(Arm("ppo", w, w, variant)), finals.get(Arm("ppo_tc", w, w, variant))
        if a and b and a.n and b.n:
            ratios.append(a.value / b.value)
    add("terminal_constraint", "the integral input improves the return ~10x (ppo / ppo_tc)", "~10x",
        ", ".join(f"{r:.2g}x" for r in ratios) or "n/a", all(r >= 5 for r in ratios) if ratios else None, 9000,
        len(ratios), ">= 5x at every width", episodes)

    # stability
    st_arms = pool.arms("stability")
    table = stability_table(pool, st_arms)
    ppo_arm, cppo_arm = (next((a for a in st_arms if a.algo == name), None) for name in ("ppo_tc", "cppo"))
    for arm, target in ((ppo_arm, -100.0), (cppo_arm, -70.0)):
        if arm is None:
            continue
        v = final_returns(pool, arm)
        e = _est(v)
        add("stability", f"{arm.label}: final training return", f"~{target:.0f}", e,
            _within_factor(e.value, target, 2) if e.n else None, 9000, e.n, "within a factor 2", episodes, seeds=v)
    t_ppo = table[table["algo"] == "ppo_tc"] if not table.empty else table
    t_cppo = table[table["algo"] == "cppo"] if not table.empty else table
    if not t_ppo.empty:
        last = t_ppo.sort_values("mark").iloc[-1]
        add("stability", "PPO: fraction with error > 0.4 at the last mark", "< 0.5% (at 9000), > 0",
            Estimate(last["frac_gt_0.4"], last["frac_gt_0.4_lo"], last["frac_gt_0.4_hi"], int(last["n"])),
            0 < last["frac_gt_0.4"] < 0.005, 9000, int(last["n"]), "0 < mean < 0.5%", int(last["mark"]),
            percent=True, seeds=_seeds_of(last["frac_gt_0.4_per_seed"]))
        for mark, paper in ((5000, 0.0006), (6000, 0.0014), (9000, 0.0085)):
            row = t_ppo[t_ppo["mark"] == mark]
            if row.empty:  # this scale does not evaluate at the paper's mark
                out.append(Claim("stability", f"PPO: fraction with error > 0.2 at episode {mark}", _pct(paper),
                                 f"no evaluation at {mark} (marks {marks})", NOT_RUN if mark not in marks else NO_DATA,
                                 "within a factor 3", episode=mark))
                continue
            r = row.iloc[0]
            add("stability", f"PPO: fraction with error > 0.2 at episode {mark}", _pct(paper),
                Estimate(r["frac_gt_0.2"], r["frac_gt_0.2_lo"], r["frac_gt_0.2_hi"], int(r["n"])),
                _within_factor(r["frac_gt_0.2"], paper, 3), mark, int(r["n"]), "within a factor 3", mark,
                percent=True, seeds=_seeds_of(r["frac_gt_0.2_per_seed"]))
        first = t_ppo.sort_values("mark").iloc[0]
        add("stability", "PPO: the fraction > 0.2 grows with training", "grows (4000 -> 9000)",
            f"{_pct(first['frac_gt_0.2'])} at {first['mark']} -> {_pct(last['frac_gt_0.2'])} at {last['mark']}",
            last["frac_gt_0.2"] > first["frac_gt_0.2"], 9000, int(last["n"]), "last mark above the first",
            int(last["mark"]))
        n_fail = int(t_ppo["failures_gt_0.4"].sum())
        shares = {c: int(t_ppo[c].sum()) for c in FAILURE_CLASSES}
        add("stability", "PPO failures (> 0.4): mostly oscillating, a fair amount drifting, few stuck",
            "osc > drift > stuck", ", ".join(f"{c} {v}" for c, v in shares.items()) + f" of {n_fail} (all marks)",
            (shares["oscillating"] > shares["drifting"] > shares["stuck"]) if n_fail else None, 9000,
            n_fail, "counts ordered osc > drift > stuck", int(last["mark"]))
    if not t_cppo.empty:
        worst = t_cppo["frac_gt_0.2"].max()
        add("stability", "C-PPO: no trajectory with error > 0.2 (or 0.4) at any mark", "0 (all marks)",
            f"max over marks {_pct(worst)} (n={int(t_cppo['n'].min())} seeds, {int(t_cppo['trajectories'].sum())} "
            "trajectories)", worst == 0, 0, int(t_cppo["n"].min()), "every seed, every mark exactly 0",
            int(t_cppo["mark"].max()))

    # generalization
    gen_ep = int(pool.scale.get("generalization_episode", 0))
    for arm in pool.arms("generalization"):
        g = _arm(pool.general, arm) if not pool.general.empty else pool.general
        v = seed_fraction(g, lambda d: (d[names.FINAL_E_F] > FORCE_TOL) | (d[names.FINAL_E_X] > POSITION_TOL))
        miss = _est(v, fraction=True)
        if arm.algo == "ppo_tc":
            add("generalization", "PPO: misses a threshold on most shifted trajectories",
                "most (> 50%, at 5000)", miss, miss.value > 0.5 if miss.n else None, 5000, miss.n, "mean > 50%",
                gen_ep, percent=True, seeds=v)
            if not g.empty:
                add("generalization", "PPO: largest errors on the shifted distribution", "~2.5 force, ~0.25 position",
                    f"{g[names.FINAL_E_F].max():.3g} force, {g[names.FINAL_E_X].max():.3g} position",
                    _within_factor(g[names.FINAL_E_F].max(), 2.5, 2) and _within_factor(g[names.FINAL_E_X].max(),
                                                                                         0.25, 2),
                    5000, g["seed"].nunique(), "both within a factor 2", gen_ep)
        elif arm.algo == "cppo":
            add("generalization", "C-PPO: misses a threshold on the shifted distribution",
                "0.01% (8 of 8000, at 5000)", miss, miss.value <= 0.001 if miss.n else None, 5000, miss.n,
                "mean <= 0.1%", gen_ep, percent=True, seeds=v)

    # overfitting
    def collapsed(arm: Arm) -> tuple[bool | None, str, int]:
        c = binned_curve(pool, arm)
        if c.empty:
            return None, "n/a", 0
        peak, final = c["mean"].max(), c["mean"].iloc[-1]
        return final < peak - 0.5 * abs(peak), f"peak {peak:.3g}, final {final:.3g}", int(c["n"].min())

    for arm, expect, text in ((Arm("ppo_tc", 256, 256, variant), True, "PPO 3x256 collapses (after rising to ~-100)"),
                              (Arm("ppo_tc", 512, 512, variant), True, "PPO 3x512 collapses"),
                              (Arm("cppo", 512, 512, variant), True, "C-PPO 3x512/3x512 is unstable (collapses)"),
                              (Arm("cppo", 256, 256, variant), False, "C-PPO 3x256 learns (no collapse)"),
                              (Arm("cppo", 512, 32, variant), False, "C-PPO 3x512/3x32 learns (no collapse)"),
                              (Arm("ppo_tc", 512, 32, variant), True, "PPO 3x512/3x32 fails (collapses)")):
        ok, ours, n = collapsed(arm)
        if ok is None and "overfitting" not in pool.scale.get("presets", ["overfitting"]):
            ours = "preset not run at this scale (scale.presets)"
        add("overfitting", text, "collapses" if expect else "learns", ours,
            None if ok is None else ok == expect, 3000, n,
            "collapse: last curve bin below peak - 0.5 abs(peak) (binned mean over seeds)", episodes)
    out += audit_claims(pool)
    return out


def _seeds_of(text: str) -> pd.Series:
    """The inverse of `stats.per_seed_text`."""
    pairs = [p.split(":") for p in str(text).split(";") if p]
    return pd.Series({int(k): float(v) for k, v in pairs}, dtype=float)


def pi_rows(pool: Pool) -> list[dict]:
    """The PI baseline: one deterministic run per distribution (Wilson intervals over its trajectories)."""
    rows = []
    if pool.pi_eval.empty:
        return rows
    for dist, g in pool.pi_eval.groupby(names.DISTRIBUTION):
        n = len(g)
        row = {"distribution": dist, "trajectories": n,
               "return (first 4000 steps)": f"{g[names.RETURN_TRAIN_HORIZON].mean():.4g}"}
        for thr in (0.4, 0.2):
            row[f"error > {thr}"] = wilson(int((g[names.FINAL_ERROR] > thr).sum()), n).format(percent=True)
        miss = (g[names.FINAL_E_F] > FORCE_TOL) | (g[names.FINAL_E_X] > POSITION_TOL)
        row["misses force 0.1 / position 0.01"] = wilson(int(miss.sum()), n).format(percent=True)
        rows.append(row)
    return rows


def _md_table(rows: list[dict]) -> str:
    if not rows:
        return "(none)\n"
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]).replace("|", "/") for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_paper(pool: Pool, out: Path) -> list[Path]:
    """All four figures, their CSVs, claims.csv and report.md under `out`; returns the paths written."""
    written: list[Path] = []
    tc = pool.arms("terminal_constraint")
    written += curves_figure(pool, out, "terminal_constraint",
                             {"without the integral (ppo)": [a for a in tc if a.algo == "ppo"],
                              "with the integral (ppo_tc)": [a for a in tc if a.algo == "ppo_tc"]})
    paths, _ = stability_figure(pool, out, pool.arms("stability"))
    written += paths
    written += generalization_figure(pool, out, pool.arms("generalization"))
    of = pool.arms("overfitting")
    written += curves_figure(pool, out, "overfitting",
                             {"PPO (ppo_tc)": [a for a in of if a.algo == "ppo_tc"],
                              "C-PPO": [a for a in of if a.algo == "cppo"]})
    paths, _ = audit_figure(pool, out)
    written += paths
    written += knobs_figure(pool, out, pool.arms("stability"))
    cl = claims(pool)
    columns = [f.name for f in dataclasses.fields(Claim)]
    pd.DataFrame([c.__dict__ for c in cl], columns=columns).to_csv(out / CLAIMS_FILE, index=False)
    written.append(out / CLAIMS_FILE)
    written.append(write_report(pool, out, cl))
    return written


def write_report(pool: Pool, out: Path, cl: list[Claim]) -> Path:
    from peglab.store import atomic_write

    sc = pool.scale
    counts: dict[str, int] = {}
    for c in cl:
        counts[c.verdict] = counts.get(c.verdict, 0) + 1
    common = label(pool.common)
    parts = [f"# peglab report: {out}\n",
             *([f"Every cell here overrides its groups' defaults with `{common}`.\n"] if common else []),
             f"Scale `{sc.get('name')}`: {sc.get('episodes')} training episodes per cell, evaluation at "
             f"{sc.get('eval_marks')} on {sc.get('eval_trajectories')} trajectories, seeds {sc.get('seeds')}, "
             f"generalisation at episode {sc.get('generalization_episode')}. The paper: 9000 episodes, 8000 "
             "trajectories, 5 seeds, generalisation at 5000.\n",
             "Ours: mean over seeds [95% Student-t interval] (n = seeds; each seed's value in claims.csv); within "
             "one run (PI) a Wilson interval. `at episode`: where ours was measured (a final training return: the "
             "last 10% of episodes up to it). A claim the paper makes at an episode this scale does not reach reads "
             "`not run at this scale`, ours shown all the same. "
             f"Verdicts: {', '.join(f'{v} {k}' for k, v in sorted(counts.items()))}.\n",
             "## Claims (SPEC §5, and the audit)",
             _md_table([{"experiment": c.experiment, "claim": c.claim, "paper": c.paper, "ours": c.ours,
                         "at episode": c.episode, "verdict": c.verdict, "criterion": c.criterion} for c in cl]),
             "## The stability audit against the rollouts",
             "Figure `audit.png` / `.pdf`, data `" + AUDIT_CSV + "` (one row per cell, mark and distribution). "
             "The audit (design §7) predicts from the policy's Jacobians alone the fraction of (mu, goal) draws "
             "whose goal equilibrium is unstable (`eq_unstable`) or missing (`eq_missing`); the rollouts measure "
             "the fraction of test trajectories with final error > 0.2 (design §8.4's comparison) on other draws "
             "of the same distribution. "
             f"Criterion: {AUDIT_CRITERION}.\n",
             _md_table(audit_summary(audit_table(pool))),
             "## The stability arms' policies, read as controllers",
             ("Figure `knobs_stability.png` / `.pdf`, data `" + KNOBS_CSV + "` (each seed's value in `per_seed`): "
              "`peglab knobs` reads every checkpoint's deterministic policy at the goal (e = 0, sigma = 0): its "
              "gains du/de and du/dsigma, its action there, the exploration std, and C-PPO's gain knobs m. Means "
              "over seeds:\n" if not pool.knobs.empty else
              "Not drawn: no `knobs.csv` in the sweep folder (`peglab knobs <sweep folder>` writes it; `make "
              "reproduce-paper` runs it).\n"),
             _md_table(knobs_rows(pool, pool.arms("stability"))) if not pool.knobs.empty else "",
             "## PI baseline (algo=pi, no learning)", _md_table(pi_rows(pool)),
             "## Cells"]
    for exp in ("terminal_constraint", "stability", "generalization", "overfitting"):
        if exp not in sc.get("presets", [exp]):
            parts.append(f"- `{exp}`: preset not run at this scale (`scale.presets`); cells it shares with the "
                         f"presets that ran are in its figure `{exp}.png` / `.pdf`, data `{exp}.csv`\n")
            continue
        expected = pool.expected(exp)
        missing = [(arm, s, st) for arm, s in expected
                   if (st := pool.status_of(arm, s, generalization=exp == "generalization")) != names.DONE]
        parts.append(f"- `{exp}`: {len(expected) - len(missing)} of {len(expected)} cells done"
                     + ("; not in the numbers: " + ", ".join(f"{a.label} seed {s} ({st})" for a, s, st in missing)
                        if missing else "") + f"; figure `{exp}.png` / `.pdf`, data `{exp}.csv`\n")
    path = out / REPORT_FILE
    atomic_write(path, "\n".join(p.strip("\n") + "\n" for p in parts))
    return path
