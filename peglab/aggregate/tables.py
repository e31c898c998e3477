"""The tables behind a sweep's figures and claims: per-seed numbers, per-arm estimates, the audit beside the
rollouts, the policies' knobs, the PI baseline (pandas only; never plots, never imports torch).

Statistics: a cell's number is computed from its own trajectories/episodes; across seeds the mean gets
a 95% Student-t interval and n (`stats.seed_mean`; why t: its docstring), clipped to what the quantity can take
(a fraction to [0, 1], a return to <= 0), the per-seed values beside it; a fraction within one run (the PI
baseline) gets a Wilson interval. Trajectories are never treated as if they were runs. Learning curves are one
point per collector batch, binned into `CURVE_BINS` bins of training episodes per cell where longer, before they
are compared across seeds (docs/protocol.md, "Statistics").
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

from peglab import names
from peglab.aggregate.curve_rules import per_batch
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.outcomes import seed_outcomes
from peglab.aggregate.stats import Estimate, per_seed_text, seed_fractions, seed_mean, wilson

CURVE_BINS = 20
PAPER_GT_02 = ((5000, 0.0006), (6000, 0.0014), (9000, 0.0085))  # the paper's one run: fraction > 0.2 at a mark
FORCE_TOL, POSITION_TOL = 0.1, 0.01  # the generalisation test's thresholds (docs/protocol.md)
FAILURE_CLASSES = names.FAILURE_CLASSES
CURVE_COLUMNS = ["experiment", "arm", "algo", "actor", "critic", "kind", "episode", "mean", "lo", "hi", "n", "median"]
STABILITY_COLUMNS = ["algo", "arm", "mark", "frac_gt_0.4", "frac_gt_0.4_lo", "frac_gt_0.4_hi", "n", "frac_gt_0.2",
                     "frac_gt_0.2_lo", "frac_gt_0.2_hi", "eval_return", "eval_return_lo", "eval_return_hi",
                     "failures_gt_0.4", "failures_gt_0.2", "trajectories", *FAILURE_CLASSES, "frac_gt_0.4_per_seed",
                     "frac_gt_0.2_per_seed", "eval_return_per_seed"]


def pct(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.3g}%"


# ------------------------------------------------------------------------------------------------ per-cell numbers
def final_returns(pool: Pool, arm: Arm) -> pd.Series:
    """Per seed: the mean training return over the cell's last 10% of episodes (`names.tenth`)."""
    cu = arm_rows(pool.curve, arm)
    if cu.empty:
        return pd.Series(dtype=float)
    out = {}
    for seed, g in cu.groupby("seed"):
        v = g.sort_values("episodes")["value"].to_numpy(float)
        out[seed] = v[-names.tenth(len(v)):].mean()
    return pd.Series(out)


def binned_curve(pool: Pool, arm: Arm) -> pd.DataFrame:
    """Training return binned per cell (`seed_curves`), then mean [Student-t interval] over seeds, per bin."""
    per_seed = seed_curves(pool, arm)
    rows = []
    for episode, g in per_seed.groupby("episode"):
        est = estimate(g["value"])
        rows.append({"episode": episode, "mean": est.value, "lo": est.lo, "hi": est.hi, "n": est.n})
    return pd.DataFrame(rows, columns=["episode", "mean", "lo", "hi", "n"])


def arm_rows(df: pd.DataFrame, arm: Arm) -> pd.DataFrame:
    if df.empty:
        return df
    return df[(df["algo"] == arm.algo) & (df["actor"] == arm.actor) & (df["critic"] == arm.critic)
              & (df["variant"] == arm.variant)]


def seed_fraction(df: pd.DataFrame, flag: Callable[[pd.DataFrame], pd.Series]) -> pd.Series:
    """Per seed: the fraction of that cell's trajectories where `flag` holds (`stats.seed_fractions`)."""
    if df.empty:
        return pd.Series(dtype=float)
    return seed_fractions(df.assign(_flag=flag(df)), seed_col="seed", flag_col="_flag")


FRACTION_BOUNDS, RETURN_BOUNDS = (0.0, 1.0), (-math.inf, 0.0)  # what the quantities can take: every reward is <= 0


def estimate(values: pd.Series, fraction: bool = False) -> Estimate:
    """Mean over seeds with its Student-t interval, clipped to what the quantity can take: a fraction's to [0, 1],
    a return's to <= 0 (every reward is negative; an interval reaching above 0 is the t interval's symmetry)."""
    return seed_mean(values.to_numpy(float), bounds=FRACTION_BOUNDS if fraction else RETURN_BOUNDS)


def seed_curves(pool: Pool, arm: Arm) -> pd.DataFrame:
    """Each seed's training return as a time series: columns seed, episode, value. One point per collector batch
    (`curve_rules.per_batch`: the episodes a batch finishes end at the same frame, so their spread is across envs,
    not time) at the episodes reached by its end; where a cell has more than `CURVE_BINS` batches, the batch means
    are averaged in `CURVE_BINS` equal bins of episodes, each drawn at its right edge, or at the last episode any
    seed reached in it where that is earlier (a sweep still running, read with --partial)."""
    cu = arm_rows(pool.curve, arm)
    episodes = int(pool.scale.get("episodes", 0))
    if cu.empty or episodes <= 0:
        return pd.DataFrame(columns=["seed", "episode", "value"])
    batches = pd.concat([per_batch(g).assign(seed=seed) for seed, g in cu.groupby("seed")], ignore_index=True)
    if batches.groupby("seed").size().max() <= CURVE_BINS:
        return batches.rename(columns={"batch_mean": "value"})[["seed", "episode", "value"]]
    edges = np.linspace(0, episodes, CURVE_BINS + 1)
    batches = batches.assign(bin=np.clip(np.searchsorted(edges, batches["episode"], side="left") - 1, 0,
                                         CURVE_BINS - 1))
    per_seed = batches.groupby(["seed", "bin"])["batch_mean"].mean().reset_index(name="value")
    reached = batches.groupby("bin")["episode"].max()
    x = np.minimum(edges[per_seed["bin"].to_numpy() + 1], reached.loc[per_seed["bin"]].to_numpy())
    return per_seed.assign(episode=x)[["seed", "episode", "value"]]


def deterministic_returns(pool: Pool, arm: Arm) -> pd.DataFrame:
    """Each seed's deterministic return at each evaluation mark (train distribution, first train_horizon steps:
    the same horizon as a training episode): columns seed, mark, value."""
    ev = arm_rows(pool.eval, arm)
    if ev.empty:
        return pd.DataFrame(columns=["seed", "mark", "value"])
    ev = ev[ev[names.DISTRIBUTION] == "train"]
    out = ev.groupby(["seed", names.EVAL_MARK])[names.RETURN_TRAIN_HORIZON].mean().reset_index()
    return out.rename(columns={names.EVAL_MARK: "mark", names.RETURN_TRAIN_HORIZON: "value"})


def seed_failure_kinds(pool: Pool, arms: list[Arm]) -> pd.DataFrame:
    """Per arm and seed at the arm's last mark (train distribution): the failures (final error > 0.4) by kind, as
    counts, with the seed's failures and trajectories; a seed with no failure has a row of zeros."""
    rows = []
    ev = pool.eval[pool.eval[names.DISTRIBUTION] == "train"] if not pool.eval.empty else pool.eval
    for arm in arms:
        a = arm_rows(ev, arm)
        if a.empty:
            continue
        last = a[a[names.EVAL_MARK] == a[names.EVAL_MARK].max()]
        for seed, g in last.groupby("seed"):
            failed = g[g[names.FINAL_ERROR] > 0.4]
            rows.append({"arm": arm.label, "seed": int(seed), "mark": int(g[names.EVAL_MARK].iloc[0]),
                         "failures": len(failed), "trajectories": len(g),
                         **{cls: int((failed[names.FAILURE_CLASS] == cls).sum()) for cls in FAILURE_CLASSES}})
    return pd.DataFrame(rows, columns=["arm", "seed", "mark", "failures", "trajectories", *FAILURE_CLASSES])


def stability_table(pool: Pool, arms: list[Arm]) -> pd.DataFrame:
    """Per arm and mark: fractions with final error > 0.4 / > 0.2 (mean over seeds, and each seed's), the
    deterministic return (over the first train_horizon steps, comparable to a training episode's), and the failure
    classes of the > 0.4 failures (pooled counts: shares of a class among failures)."""
    rows = []
    ev = pool.eval[pool.eval[names.DISTRIBUTION] == "train"] if not pool.eval.empty else pool.eval
    for arm in arms:
        a = arm_rows(ev, arm)
        for mark, g in (a.groupby(names.EVAL_MARK) if not a.empty else []):
            row = {"algo": arm.algo, "arm": arm.label, "mark": int(mark)}
            for thr in (0.4, 0.2):
                v = seed_fraction(g, lambda d, t=thr: d[names.FINAL_ERROR] > t)
                e = estimate(v, fraction=True)
                row |= {f"frac_gt_{thr}": e.value, f"frac_gt_{thr}_lo": e.lo, f"frac_gt_{thr}_hi": e.hi, "n": e.n,
                        f"frac_gt_{thr}_per_seed": per_seed_text(v)}
            v = g.groupby("seed")[names.RETURN_TRAIN_HORIZON].mean()
            ret = estimate(v)
            row |= {"eval_return": ret.value, "eval_return_lo": ret.lo, "eval_return_hi": ret.hi,
                    "eval_return_per_seed": per_seed_text(v)}
            failed = g[g[names.FINAL_ERROR] > 0.4]
            row["failures_gt_0.4"] = len(failed)
            row["failures_gt_0.2"] = int((g[names.FINAL_ERROR] > 0.2).sum())
            row["trajectories"] = len(g)
            for cls in FAILURE_CLASSES:
                row[cls] = int((failed[names.FAILURE_CLASS] == cls).sum()) if len(failed) else 0
            rows.append(row)
    return pd.DataFrame(rows, columns=STABILITY_COLUMNS)


# ------------------------------------------------------------------------------------------------ the audit
AUDIT_TABLE_COLUMNS = ["source", "arm", "algo", "actor", "critic", "seed", "mark", "distribution", "rule",
                       "eq_unstable", "eq_missing", "predicted", "predicted_lo", "predicted_hi", "predicted_gt_0.4",
                       "predicted_gt_0.4_lo", "predicted_gt_0.4_hi", "audit_n", "frac_gt_0.2", "frac_gt_0.2_lo",
                       "frac_gt_0.2_hi", "frac_gt_0.4", "frac_gt_0.4_lo", "frac_gt_0.4_hi", "trajectories",
                       "agree_0.2", "agree_0.4", "agree"]
AUDIT_FACTOR, AUDIT_SHARE = 2.0, 0.8
AUDIT_CSV = "audit_vs_rollouts.csv"  # in the report folder (a cell's own audit.csv is what it is built from)
EQUILIBRIUM_RULE, GOAL_RULE = "equilibrium", "goal"  # what the audit predicted from (`audit_table`'s `rule`)
AUDIT_CRITERION = (f">= {AUDIT_SHARE:.0%} of the (seed, mark, distribution) points agree: at each threshold (0.2 "
                   f"and 0.4) the 95% Wilson intervals of the rollouts' fraction above it (over its test "
                   f"trajectories) and of the audit's predicted fraction above it (pred_gt_*, over its draws: the "
                   f"closed loop's own equilibrium per draw) overlap, or the two fractions lie within a factor "
                   f"{AUDIT_FACTOR:g}; an audit written before the equilibrium predictions (rule `goal`) sets "
                   f"eq_unstable + eq_missing beside the fraction above 0.2 only")


def audit_agrees(predicted: Estimate, measured: Estimate) -> bool:
    """AUDIT_CRITERION for one point, each side's sampling uncertainty counted: a few hundred test trajectories
    cannot tell 0.1% from 0.3%, nor 20000 draws 25.0% from 25.5%. The goal rule sets "predicted unstable or no
    equilibrium" beside "simulated error > 0.2": an unstable goal cannot be settled at, and a missing equilibrium
    leaves a steady error whose size the audit does not know (often between 0.2 and 0.4), so the stricter
    threshold is the one to compare (docs/protocol.md, "The stability audit", its last paragraph)."""
    if predicted.n == 0 or measured.n == 0:
        return False
    if measured.lo <= predicted.hi and predicted.lo <= measured.hi:
        return True
    p, m = predicted.value, measured.value
    return p > 0 and m > 0 and 1 / AUDIT_FACTOR <= m / p <= AUDIT_FACTOR


def audit_table(pool: Pool) -> pd.DataFrame:
    """Per cell, mark and distribution that has both: the audit's predicted fractions above 0.2 and 0.4
    (pred_gt_*, over audit.samples draws; an older audit's eq_unstable + eq_missing, rule `goal`) beside the
    rollouts' fractions on the same distribution (other draws of it: fractions compare, trajectories do not,
    peglab.aggregate.confusion compares them trajectory by trajectory), each with its Wilson interval, and whether
    they agree at each threshold (`audit_agrees`) and at both (`agree`)."""
    if pool.audit.empty:
        return pd.DataFrame(columns=AUDIT_TABLE_COLUMNS)
    rollouts = {"training": pool.eval, "generalization": pool.general, names.PI_SOURCE: pool.pi_eval}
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
            draws = int(counts.loc[key])
            err = g[names.FINAL_ERROR]
            measured = {thr: wilson(int((err > thr).sum()), len(g)) for thr in (0.2, 0.4)}
            new = "pred_gt_0.2" in a and a["pred_gt_0.2"] == a["pred_gt_0.2"]
            pred = {0.2: float(a["pred_gt_0.2"]), 0.4: float(a["pred_gt_0.4"])} if new else \
                {0.2: float(a["eq_unstable"]) + float(a["eq_missing"])}
            pw = {thr: wilson(round(p * draws), draws) for thr, p in pred.items()}  # over the same draws
            agree = {thr: audit_agrees(pw[thr], measured[thr]) for thr in pw}
            arm = Arm(algo, int(actor), int(critic), variant)
            nan = float("nan")
            rows.append({"source": source, "arm": names.PI_SOURCE if source == names.PI_SOURCE else arm.label,
                         "algo": algo, "actor": int(actor), "critic": int(critic), "seed": seed, "mark": int(mark),
                         "distribution": dist, "rule": EQUILIBRIUM_RULE if new else GOAL_RULE,
                         "eq_unstable": float(a["eq_unstable"]), "eq_missing": float(a["eq_missing"]),
                         "predicted": pred[0.2], "predicted_lo": pw[0.2].lo, "predicted_hi": pw[0.2].hi,
                         "predicted_gt_0.4": pred.get(0.4, nan),
                         "predicted_gt_0.4_lo": pw[0.4].lo if new else nan,
                         "predicted_gt_0.4_hi": pw[0.4].hi if new else nan, "audit_n": draws,
                         **{f"frac_gt_{thr}{end}": getattr(measured[thr], part)
                            for thr in (0.2, 0.4) for end, part in (("", "value"), ("_lo", "lo"), ("_hi", "hi"))},
                         "trajectories": len(g), "agree_0.2": agree[0.2], "agree_0.4": agree.get(0.4, nan),
                         "agree": all(agree.values())})
    return pd.DataFrame(rows, columns=AUDIT_TABLE_COLUMNS)


def audit_summary(table: pd.DataFrame) -> list[dict]:
    """The audit table per (source, arm, distribution): points, share agreeing (at both thresholds and at each),
    mean predicted and measured."""
    rows = []
    for (source, arm, dist), g in (table.groupby(["source", "arm", "distribution"], sort=False)
                                   if not table.empty else []):
        rule = ", ".join(sorted(g["rule"].unique()))
        a04 = g["agree_0.4"].dropna()
        rows.append({"rollouts from": source, "arm": arm, "distribution": dist, "rule": rule,
                     "points (seed x mark)": len(g), "agree": f"{g['agree'].mean():.0%}",
                     "agree > 0.2": f"{g['agree_0.2'].mean():.0%}",
                     "agree > 0.4": f"{a04.astype(float).mean():.0%}" if len(a04) else "n/a",
                     "predicted > 0.2 / > 0.4": f"{pct(g['predicted'].mean())} / "
                                               f"{pct(g['predicted_gt_0.4'].mean())}",
                     "measured > 0.2 / > 0.4": f"{pct(g['frac_gt_0.2'].mean())} / {pct(g['frac_gt_0.4'].mean())}",
                     "diagnostics: eq_unstable, eq_missing": f"{pct(g['eq_unstable'].mean())}, "
                                                            f"{pct(g['eq_missing'].mean())}",
                     "marks": ", ".join(str(m) for m in sorted(g["mark"].unique()))})
    return rows


KNOBS_CSV = "knobs_stability.csv"


def knobs_table(pool: Pool, arms: list[Arm]) -> pd.DataFrame:
    """Per arm, checkpoint episode and knob: the mean over seeds and each seed's value (`peglab knobs`), beside
    the training return around that episode and the deterministic return where the episode is an eval mark."""
    if pool.knobs.empty:
        return pd.DataFrame(columns=["arm", "episode", "knob", "mean", "per_seed"])
    rows = []
    for arm in arms:
        k = arm_rows(pool.knobs, arm)
        for (episode, knob), g in k.groupby(["episode", "knob"]):
            v = g.set_index("seed")["value"].sort_index()
            rows.append({"arm": arm.label, "episode": int(episode), "knob": knob, "mean": float(v.mean()),
                         "per_seed": per_seed_text(v)})
    return pd.DataFrame(rows, columns=["arm", "episode", "knob", "mean", "per_seed"])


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
        cu = arm_rows(pool.curve, arm)
        for episode, g in t.groupby("episode"):
            near = cu[(cu["episodes"] > episode - 100) & (cu["episodes"] <= episode)] if not cu.empty else cu
            row = {"arm": arm.label, "episode": episode,
                   "training return (100 ep. before)": f"{near['value'].mean():.4g}" if len(near) else "",
                   "deterministic return": f"{det[episode]:.4g}" if episode in det.index else ""}
            row |= {knob: f"{v:.3g}" for knob, v in g.set_index("knob")["mean"].items()}
            rows.append(row)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return [{k: r.get(k, "") for k in keys} for r in rows]


def outcomes_table(pool: Pool) -> pd.DataFrame:
    """Each training seed's outcome at its last mark (`outcomes.seed_outcomes`)."""
    return seed_outcomes(pool.eval, {str(c.root): c.config for c in pool.cells})


def seeds_of(text: str) -> pd.Series:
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
        peg = names.FINAL_E_X in g  # the paper's task: its horizon and its generalisation thresholds
        row = {"distribution": dist, "trajectories": n,
               "return (first 4000 steps)" if peg else "return (a training episode's steps)":
               f"{g[names.RETURN_TRAIN_HORIZON].mean():.4g}"}
        for thr in (0.4, 0.2):
            row[f"error > {thr}"] = wilson(int((g[names.FINAL_ERROR] > thr).sum()), n).format(percent=True)
        if peg:
            miss = (g[names.FINAL_E_F] > FORCE_TOL) | (g[names.FINAL_E_X] > POSITION_TOL)
            row["misses force 0.1 / position 0.01"] = wilson(int(miss.sum()), n).format(percent=True)
        rows.append(row)
    return rows
