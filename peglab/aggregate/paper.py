"""The paper's four experiments from a sweep folder: figures (PNG, PDF), the CSV behind each, and report.md.

Statistics (SPEC §4): a cell's number is computed from its own trajectories/episodes; across seeds the mean gets
a 95% percentile-bootstrap interval and n (`stats.bootstrap_mean`); a fraction within one run (the PI baseline)
gets a Wilson interval. Trajectories are never bootstrapped as if they were runs. Learning curves are binned into
`CURVE_BINS` bins of training episodes per cell before averaging over seeds.

Each claim of SPEC §5 has the paper's number, ours (mean [95% interval] (n seeds)), and a verdict:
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
from peglab.aggregate.stats import Estimate, bootstrap_mean, seed_fractions, wilson
from peglab.identity import label

CURVE_BINS = 20
FINAL_SHARE = 0.1  # a cell's final return: the mean training return over its last 10% of episodes
FORCE_TOL, POSITION_TOL = 0.1, 0.01  # the generalisation test's thresholds (SPEC §4)
REPRODUCED, NOT_REPRODUCED, NOT_RUN, NO_DATA = "reproduced", "not reproduced", "not run at this scale", "no data"
FAILURE_CLASSES = ("oscillating", "drifting", "stuck")  # peglab.failures.CLASSES (torch-free copy for the aggregator)
CURVE_COLUMNS = ["experiment", "arm", "algo", "actor", "critic", "episode", "mean", "lo", "hi", "n"]
STABILITY_COLUMNS = ["algo", "arm", "mark", "frac_gt_0.4", "frac_gt_0.4_lo", "frac_gt_0.4_hi", "n", "frac_gt_0.2",
                     "frac_gt_0.2_lo", "frac_gt_0.2_hi", "eval_return", "eval_return_lo", "eval_return_hi",
                     "failures_gt_0.4", "trajectories", *FAILURE_CLASSES]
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
    n: int = 0  # seeds (a bootstrap over seeds), failures or widths: what the verdict rests on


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
    """Training return binned per cell, then mean [bootstrap] over seeds, per bin."""
    cu = _arm(pool.curve, arm)
    episodes = int(pool.scale.get("episodes", 0))
    if cu.empty or episodes <= 0:
        return pd.DataFrame(columns=["episode", "mean", "lo", "hi", "n"])
    edges = np.linspace(0, episodes, CURVE_BINS + 1)
    cu = cu.assign(bin=np.clip(np.searchsorted(edges, cu["episodes"], side="left") - 1, 0, CURVE_BINS - 1))
    per_seed = cu.groupby(["bin", "seed"])["value"].mean().reset_index()
    rows = []
    for b, g in per_seed.groupby("bin"):
        est = bootstrap_mean(g["value"].to_numpy(), n_boot=2000)
        rows.append({"episode": edges[b + 1], "mean": est.value, "lo": est.lo, "hi": est.hi, "n": est.n})
    return pd.DataFrame(rows)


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


def _est(values: pd.Series) -> Estimate:
    return bootstrap_mean(values.to_numpy(float)) if len(values) else Estimate(math.nan, math.nan, math.nan, 0)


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
    for arm in arms:
        c = binned_curve(pool, arm)
        if c.empty:
            continue
        n = int(c["n"].max())
        ax.plot(c["episode"], c["mean"], label=f"{arm.label} (n={n})")
        ax.fill_between(c["episode"], c["lo"], c["hi"], alpha=0.2)
        rows += [{"experiment": experiment, "arm": arm.label, "algo": arm.algo, "actor": arm.actor,
                  "critic": arm.critic, **r} for r in c.to_dict("records")]
    ax.set_xlabel("training episode")
    ax.set_ylabel("training return per episode")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no cells done", transform=ax.transAxes, ha="center")


def curves_figure(pool: Pool, out: Path, experiment: str, panels: dict[str, list[Arm]]) -> list[Path]:
    plt = _plot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False, sharey=True)
    rows: list[dict] = []
    for ax, (title, arms) in zip(axes[0], panels.items(), strict=True):
        _curves_panel(ax, pool, arms, rows, experiment)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{experiment}: mean training return (95% bootstrap over seeds)", fontsize=10)
    pd.DataFrame(rows, columns=CURVE_COLUMNS).to_csv(out / f"{experiment}.csv", index=False)
    return _save(fig, out, experiment)


def stability_table(pool: Pool, arms: list[Arm]) -> pd.DataFrame:
    """Per arm and mark: fractions with final error > 0.4 / > 0.2 (mean over seeds), deterministic return, and the
    failure classes of the > 0.4 failures (pooled counts: shares of a class among failures)."""
    rows = []
    ev = pool.eval[pool.eval[names.DISTRIBUTION] == "train"] if not pool.eval.empty else pool.eval
    for arm in arms:
        a = _arm(ev, arm)
        for mark, g in (a.groupby(names.EVAL_MARK) if not a.empty else []):
            row = {"algo": arm.algo, "arm": arm.label, "mark": int(mark)}
            for thr in (0.4, 0.2):
                e = _est(seed_fraction(g, lambda d, t=thr: d[names.FINAL_ERROR] > t))
                row |= {f"frac_gt_{thr}": e.value, f"frac_gt_{thr}_lo": e.lo, f"frac_gt_{thr}_hi": e.hi, "n": e.n}
            ret = _est(g.groupby("seed")[names.RETURN_TRAIN_HORIZON].mean())
            row |= {"eval_return": ret.value, "eval_return_lo": ret.lo, "eval_return_hi": ret.hi}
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
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    _curves_panel(axes[0], pool, arms, [], "stability")
    axes[0].set_title("training return", fontsize=9)
    for arm in arms:
        t = table[table["arm"] == arm.label] if not table.empty else table
        if t.empty:
            continue
        for thr, style in ((0.4, "-o"), (0.2, "--s")):
            axes[1].errorbar(t["mark"], 100 * t[f"frac_gt_{thr}"],
                             yerr=[100 * (t[f"frac_gt_{thr}"] - t[f"frac_gt_{thr}_lo"]),
                                   100 * (t[f"frac_gt_{thr}_hi"] - t[f"frac_gt_{thr}"])],
                             fmt=style, capsize=3, label=f"{arm.label}: error > {thr}")
    axes[1].set_xlabel("training episode")
    axes[1].set_ylabel("% of test trajectories")
    axes[1].set_title("stability test: final error above threshold", fontsize=9)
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

    def add(exp, claim, paper, ours, ok, needs, n, criterion, percent=False):
        """`ours`: an Estimate (its numbers go to the value/lo/hi/n columns too) or a text."""
        verdict = _verdict(ok, needs, episodes, n)
        if isinstance(ours, Estimate):
            out.append(Claim(exp, claim, paper, ours.format(percent=percent), verdict, criterion,
                             float(ours.value), float(ours.lo), float(ours.hi), int(ours.n)))
        else:
            out.append(Claim(exp, claim, paper, ours, verdict, criterion, n=int(n)))

    # terminal_constraint: -1000 without the integral, -100 with it, similar for all widths
    tc = pool.arms("terminal_constraint")
    finals = {arm: _est(final_returns(pool, arm)) for arm in tc}
    for arm in tc:
        target = -1000.0 if arm.algo == "ppo" else -100.0
        e = finals[arm]
        add("terminal_constraint", f"{arm.label}: final training return", f"~{target:.0f}", e,
            _within_factor(e.value, target, 2) if e.n else None, 9000, e.n, "within a factor 2 of the paper's")
    ppo_tc = [finals[a] for a in tc if a.algo == "ppo_tc" and finals[a].n]
    if ppo_tc:
        vals = [e.value for e in ppo_tc]
        spread = max(vals) / min(vals) if min(vals) < 0 and max(vals) < 0 else math.inf
        add("terminal_constraint", "ppo_tc: similar return at 3x16, 3x32, 3x64", "similar",
            f"{min(vals):.3g} .. {max(vals):.3g}", 1 / 2 <= spread <= 2, 9000, len(vals), "widths within a factor 2")
    ratios = []
    for w in sorted({a.actor for a in tc}):
        a, b = finals.get(Arm("ppo", w, w, variant)), finals.get(Arm("ppo_tc", w, w, variant))
        if a and b and a.n and b.n:
            ratios.append(a.value / b.value)
    add("terminal_constraint", "the integral input improves the return ~10x (ppo / ppo_tc)", "~10x",
        ", ".join(f"{r:.2g}x" for r in ratios) or "n/a", all(r >= 5 for r in ratios) if ratios else None, 9000,
        len(ratios), ">= 5x at every width")

    # stability
    st_arms = pool.arms("stability")
    table = stability_table(pool, st_arms)
    ppo_arm, cppo_arm = (next((a for a in st_arms if a.algo == name), None) for name in ("ppo_tc", "cppo"))
    for arm, target in ((ppo_arm, -100.0), (cppo_arm, -70.0)):
        if arm is None:
            continue
        e = _est(final_returns(pool, arm))
        add("stability", f"{arm.label}: final training return", f"~{target:.0f}", e,
            _within_factor(e.value, target, 2) if e.n else None, 9000, e.n, "within a factor 2")
    t_ppo = table[table["algo"] == "ppo_tc"] if not table.empty else table
    t_cppo = table[table["algo"] == "cppo"] if not table.empty else table
    if not t_ppo.empty:
        last = t_ppo.sort_values("mark").iloc[-1]
        add("stability", f"PPO: fraction with error > 0.4 at the last mark (ours: {last['mark']})",
            "< 0.5% (at 9000), > 0", Estimate(last["frac_gt_0.4"], last["frac_gt_0.4_lo"], last["frac_gt_0.4_hi"],
                                              int(last["n"])),
            0 < last["frac_gt_0.4"] < 0.005, 9000, int(last["n"]), "0 < mean < 0.5%", percent=True)
        for mark, paper in ((5000, 0.0006), (6000, 0.0014), (9000, 0.0085)):
            row = t_ppo[t_ppo["mark"] == mark]
            if row.empty:  # this scale does not evaluate at the paper's mark
                out.append(Claim("stability", f"PPO: fraction with error > 0.2 at episode {mark}", _pct(paper),
                                 f"no evaluation at {mark} (marks {marks})", NOT_RUN if mark not in marks else NO_DATA,
                                 "within a factor 3"))
                continue
            r = row.iloc[0]
            add("stability", f"PPO: fraction with error > 0.2 at episode {mark}", _pct(paper),
                Estimate(r["frac_gt_0.2"], r["frac_gt_0.2_lo"], r["frac_gt_0.2_hi"], int(r["n"])),
                _within_factor(r["frac_gt_0.2"], paper, 3), mark, int(r["n"]), "within a factor 3", percent=True)
        first = t_ppo.sort_values("mark").iloc[0]
        add("stability", "PPO: the fraction > 0.2 grows with training", "grows (4000 -> 9000)",
            f"{_pct(first['frac_gt_0.2'])} at {first['mark']} -> {_pct(last['frac_gt_0.2'])} at {last['mark']}",
            last["frac_gt_0.2"] > first["frac_gt_0.2"], 9000, int(last["n"]), "last mark above the first")
        n_fail = int(t_ppo["failures_gt_0.4"].sum())
        shares = {c: int(t_ppo[c].sum()) for c in FAILURE_CLASSES}
        add("stability", "PPO failures (> 0.4): mostly oscillating, a fair amount drifting, few stuck",
            "osc > drift > stuck", ", ".join(f"{c} {v}" for c, v in shares.items()) + f" of {n_fail}",
            (shares["oscillating"] > shares["drifting"] > shares["stuck"]) if n_fail else None, 9000,
            n_fail, "counts ordered osc > drift > stuck")
    if not t_cppo.empty:
        worst = t_cppo["frac_gt_0.2"].max()
        add("stability", "C-PPO: no trajectory with error > 0.2 (or 0.4) at any mark", "0 (all marks)",
            f"max over marks {_pct(worst)} (n={int(t_cppo['n'].min())} seeds, {int(t_cppo['trajectories'].sum())} "
            "trajectories)", worst == 0, 0, int(t_cppo["n"].min()), "every seed, every mark exactly 0")

    # generalization
    gen_ep = int(pool.scale.get("generalization_episode", 0))
    for arm in pool.arms("generalization"):
        g = _arm(pool.general, arm) if not pool.general.empty else pool.general
        miss = _est(seed_fraction(g, lambda d: (d[names.FINAL_E_F] > FORCE_TOL) | (d[names.FINAL_E_X] > POSITION_TOL)))
        if arm.algo == "ppo_tc":
            add("generalization", f"PPO at episode {gen_ep}: misses a threshold on most shifted trajectories",
                "most (> 50%)", miss, miss.value > 0.5 if miss.n else None, 5000, miss.n, "mean > 50%",
                percent=True)
            if not g.empty:
                add("generalization", "PPO: largest errors on the shifted distribution", "~2.5 force, ~0.25 position",
                    f"{g[names.FINAL_E_F].max():.3g} force, {g[names.FINAL_E_X].max():.3g} position",
                    _within_factor(g[names.FINAL_E_F].max(), 2.5, 2) and _within_factor(g[names.FINAL_E_X].max(),
                                                                                         0.25, 2),
                    5000, g["seed"].nunique(), "both within a factor 2")
        elif arm.algo == "cppo":
            add("generalization", f"C-PPO at episode {gen_ep}: misses a threshold on the shifted distribution",
                "0.01% (8 of 8000)", miss, miss.value <= 0.001 if miss.n else None, 5000, miss.n,
                "mean <= 0.1%", percent=True)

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
        add("overfitting", text, "collapses" if expect else "learns", ours,
            None if ok is None else ok == expect, 3000, n,
            "collapse: last curve bin below peak - 0.5 abs(peak) (binned mean over seeds)")
    return out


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
             "Ours: mean over seeds [95% bootstrap interval] (n = seeds); within one run (PI) a Wilson interval. "
             f"Verdicts: {', '.join(f'{v} {k}' for k, v in sorted(counts.items()))}.\n",
             "## Claims (SPEC §5)",
             _md_table([{"experiment": c.experiment, "claim": c.claim, "paper": c.paper, "ours": c.ours,
                         "verdict": c.verdict, "criterion": c.criterion} for c in cl]),
             "## PI baseline (algo=pi, no learning)", _md_table(pi_rows(pool)),
             "## Cells"]
    for exp in ("terminal_constraint", "stability", "generalization", "overfitting"):
        expected = pool.expected(exp)
        missing = [(arm, s, st) for arm, s in expected
                   if (st := pool.status_of(arm, s, generalization=exp == "generalization")) != names.DONE]
        parts.append(f"- `{exp}`: {len(expected) - len(missing)} of {len(expected)} cells done"
                     + ("; not in the numbers: " + ", ".join(f"{a.label} seed {s} ({st})" for a, s, st in missing)
                        if missing else "") + f"; figure `{exp}.png` / `.pdf`, data `{exp}.csv`\n")
    path = out / REPORT_FILE
    atomic_write(path, "\n".join(p.strip("\n") + "\n" for p in parts))
    return path
