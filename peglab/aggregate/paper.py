"""The paper's claims and the report of a sweep folder: claims.csv and report.md, beside the figures (plots.py)
drawn from the tables (tables.py; its docstring gives the statistics).

Each claim of SPEC §5 has the paper's number, ours (mean [95% interval] (n seeds)), the episode ours was measured
at, the criterion and a verdict: `reproduced` / `not reproduced` / `inconclusive` by the criterion, which judges
the interval, never the point (criteria.py); `not run at this scale` when the scale's training budget is below
the episode the paper reports the claim at (ours is still shown, at our last mark); `not reached yet` when an
unfinished sweep read with --partial has not got there; `no data` when its cells are missing. Where a seed did
not reach the goal (outcomes.py), a claim whose number changes is given again over the seeds that did.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from peglab import names
from peglab.aggregate import criteria
from peglab.aggregate.criteria import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED
from peglab.aggregate.data import PARTIAL_STATUSES, Arm, Pool
from peglab.aggregate.outcomes import CRITERION as OUTCOME_CRITERION
from peglab.aggregate.outcomes import OUTCOMES, REACHED
from peglab.aggregate.plots import (
    audit_figure,
    curves_figure,
    generalization_figure,
    knobs_figure,
    stability_figure,
)
from peglab.aggregate.stats import Estimate, per_seed_text, wilson
from peglab.aggregate.tables import (
    AUDIT_CRITERION,
    AUDIT_CSV,
    AUDIT_SHARE,
    FAILURE_CLASSES,
    FORCE_TOL,
    KNOBS_CSV,
    PAPER_GT_02,
    POSITION_TOL,
    arm_rows,
    audit_summary,
    audit_table,
    binned_curve,
    estimate,
    final_returns,
    knobs_rows,
    outcomes_table,
    pct,
    pi_rows,
    seed_fraction,
    seeds_of,
    stability_table,
)
from peglab.identity import label

WITHIN = ("the interval inside [paper / {0}, paper x {0}] (reproduced), outside it (not reproduced), else "
          "inconclusive")
NOT_RUN, NOT_YET, NO_DATA = "not run at this scale", "not reached yet", "no data"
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


def _verdict(ok: bool | str | None, needs_episodes: int, episodes: int, n: int, scale_episodes: int = 0) -> str:
    """`ok`: a criteria verdict (reproduced / not reproduced / inconclusive), a bool for a criterion without an
    interval (an exact count), or None for no data. `episodes`: what the cells reached (an unfinished sweep read
    with --partial: `not reached yet` where the scale would get there)."""
    if episodes < needs_episodes:
        return NOT_YET if scale_episodes >= needs_episodes else NOT_RUN
    if n == 0 or ok is None:
        return NO_DATA
    if isinstance(ok, str):
        return ok
    return REPRODUCED if ok else NOT_REPRODUCED


def _within_factor(value: float, target: float, factor: float) -> bool:
    """A point within a factor of a target: for single numbers that have no interval (a maximum over trajectories)."""
    return value * target > 0 and 1 / factor <= value / target <= factor


def audit_claims(pool: Pool) -> list[Claim]:
    """'The audit predicts the rollouts' failures', for the trained policies and for the PI baseline."""
    table = audit_table(pool)
    episodes = pool.episodes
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
                f"{pct(worst['predicted'])}, measured {pct(worst['frac_gt_0.2'])}" if n else "no audited evaluation")
        verdict = NO_DATA if not n else REPRODUCED if share >= AUDIT_SHARE else NOT_REPRODUCED
        out.append(Claim("audit", f"the audit predicts the rollouts' failures ({text})",
                         "design §8.4: 0.150 predicted, 0.135 measured", ours, verdict, AUDIT_CRITERION,
                         share, math.nan, math.nan, n, "", int(t["mark"].max()) if n else episodes))
    return out


# ------------------------------------------------------------------------------------------------ claims
REACHED_ONLY = "[seeds that reached the goal]"


def claims(pool: Pool) -> list[Claim]:
    """The claims of SPEC §5, once per variant (each prefixed with its variant where the folder has several).

    Where some seed did not reach the goal (`outcomes`), each claim whose number changes follows it a second
    time over the seeds that did, labelled `[seeds that reached the goal]`: the mean over all seeds is then
    mostly the stopped seed, and the paper's single run is one that learned."""
    out = []
    for v in pool.variants:
        p = pool.only(v)
        stopped = outcomes_table(p)
        stopped = stopped[stopped["outcome"] != REACHED]
        reached = {(c.experiment, c.claim): c for c in _claims(p.drop_seeds(stopped))} if len(stopped) else {}
        for c in _claims(p):
            both = [c]
            r = reached.get((c.experiment, c.claim))
            if r is not None and r.experiment != "audit" and (r.ours, r.verdict) != (c.ours, c.verdict):
                both.append(dataclasses.replace(r, claim=f"{REACHED_ONLY} {r.claim}"))
            out += [dataclasses.replace(x, claim=f"[{v}] {x.claim}") if v and f"[{v}]" not in x.claim else x
                    for x in both]
    return out


def _claims(pool: Pool) -> list[Claim]:
    (variant,) = pool.variants
    episodes, scale_episodes = pool.episodes, int(pool.scale.get("episodes", 0))
    marks = list(pool.scale.get("eval_marks", []))
    out: list[Claim] = []

    def add(exp, claim, paper, ours, ok, needs, n, criterion, episode, percent=False, seeds=None):
        """`ours`: an Estimate (its numbers go to the value/lo/hi/n columns too) or a text; `seeds`: the per-seed
        values behind it; `episode`: where ours was measured."""
        verdict = _verdict(ok, needs, episodes, n, scale_episodes)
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
    finals = {arm: estimate(v) for arm, v in per_seed.items()}
    for arm in tc:
        target = -1000.0 if arm.algo == "ppo" else -100.0
        e = finals[arm]
        add("terminal_constraint", f"{arm.label}: final training return", f"~{target:.0f}", e,
            criteria.within_factor(e, target, 2), 9000, e.n, WITHIN.format(2), episodes, seeds=per_seed[arm])
    ppo_tc = [finals[a] for a in tc if a.algo == "ppo_tc" and finals[a].n]
    if len(ppo_tc) >= 2:  # a comparison of widths needs two of them
        vals = [e.value for e in ppo_tc]
        spread = max(vals) / min(vals) if min(vals) < 0 and max(vals) < 0 else math.inf
        add("terminal_constraint", "ppo_tc: similar return at 3x16, 3x32, 3x64", "similar",
            f"{min(vals):.3g} .. {max(vals):.3g}", 1 / 2 <= spread <= 2, 9000, len(vals), "widths within a factor 2",
            episodes)
    ratios, judged = [], []
    for w in sorted({a.actor for a in tc}):
        a, b = finals.get(Arm("ppo", w, w, variant)), finals.get(Arm("ppo_tc", w, w, variant))
        if a and b and a.n and b.n:
            ratios.append(a.value / b.value)
            judged.append(criteria.ratio_at_least(a, b, 5))
    ratio_verdict = (None if not judged else NOT_REPRODUCED if NOT_REPRODUCED in judged
                     else REPRODUCED if set(judged) == {REPRODUCED} else INCONCLUSIVE)
    add("terminal_constraint", "the integral input improves the return ~10x (ppo / ppo_tc)", "~10x",
        ", ".join(f"{r:.2g}x" for r in ratios) or "n/a", ratio_verdict, 9000, len(ratios),
        ">= 5x at every width, from the intervals' least favourable ends (ppo's closest to 0 over ppo_tc's "
        "farthest); not: short of it even from the most favourable ends at some width; else inconclusive",
        episodes)

    # stability
    st_arms = pool.arms("stability")
    table = stability_table(pool, st_arms)
    ppo_arm, cppo_arm = (next((a for a in st_arms if a.algo == name), None) for name in ("ppo_tc", "cppo"))
    for arm, target in ((ppo_arm, -100.0), (cppo_arm, -70.0)):
        if arm is None:
            continue
        v = final_returns(pool, arm)
        e = estimate(v)
        add("stability", f"{arm.label}: final training return", f"~{target:.0f}", e,
            criteria.within_factor(e, target, 2), 9000, e.n, WITHIN.format(2), episodes, seeds=v)
    t_ppo = table[table["algo"] == "ppo_tc"] if not table.empty else table
    t_cppo = table[table["algo"] == "cppo"] if not table.empty else table
    if not t_ppo.empty:
        last = t_ppo.sort_values("mark").iloc[-1]
        est = Estimate(last["frac_gt_0.4"], last["frac_gt_0.4_lo"], last["frac_gt_0.4_hi"], int(last["n"]))
        small = criteria.below(est, 0.005)
        add("stability", "PPO: fraction with error > 0.4 at the last mark", "< 0.5% (at 9000), > 0", est,
            NOT_REPRODUCED if last["failures_gt_0.4"] == 0 else small, 9000, int(last["n"]),
            "the interval below 0.5% and at least one failing trajectory (reproduced); the interval at or above "
            "0.5%, or no failure at all (not); else inconclusive", int(last["mark"]),
            percent=True, seeds=seeds_of(last["frac_gt_0.4_per_seed"]))
        for mark, paper in PAPER_GT_02:
            row = t_ppo[t_ppo["mark"] == mark]
            if row.empty:  # this scale does not evaluate at the paper's mark
                out.append(Claim("stability", f"PPO: fraction with error > 0.2 at episode {mark}", pct(paper),
                                 f"no evaluation at {mark} (marks {marks})",
                                 NOT_RUN if mark not in marks else NOT_YET if episodes < mark else NO_DATA,
                                 WITHIN.format(3), episode=mark))
                continue
            r = row.iloc[0]
            est = Estimate(r["frac_gt_0.2"], r["frac_gt_0.2_lo"], r["frac_gt_0.2_hi"], int(r["n"]))
            add("stability", f"PPO: fraction with error > 0.2 at episode {mark}", pct(paper), est,
                criteria.within_factor(est, paper, 3), mark, int(r["n"]), WITHIN.format(3), mark,
                percent=True, seeds=seeds_of(r["frac_gt_0.2_per_seed"]))
        first = t_ppo.sort_values("mark").iloc[0]
        before, after = seeds_of(first["frac_gt_0.2_per_seed"]), seeds_of(last["frac_gt_0.2_per_seed"])
        both = before.index.intersection(after.index)  # a seed evaluated at one mark only cannot be paired
        verdict, diff, (pos, nonzero, p) = criteria.grows(before[both], after[both])
        pooled = "; ".join(f"{int(r['mark'])}: "
                           f"{wilson(int(r['failures_gt_0.2']), int(r['trajectories'])).format(percent=True)}"
                           for _, r in t_ppo.sort_values("mark").iterrows())
        add("stability", "PPO: the fraction > 0.2 grows with training", "grows (4000 -> 9000)",
            f"{pct(first['frac_gt_0.2'])} at {first['mark']} -> {pct(last['frac_gt_0.2'])} at {last['mark']}; "
            f"paired difference {diff.format(percent=True)}, {pos} seeds up, {nonzero - pos} down, "
            f"{diff.n - nonzero} unchanged (sign test p = {p:.2g}); "
            f"pooled over seeds (Wilson) {pooled}", verdict, 9000, diff.n, criteria.GROWS, int(last["mark"]))
        n_fail = int(t_ppo["failures_gt_0.4"].sum())
        shares = {c: int(t_ppo[c].sum()) for c in FAILURE_CLASSES}
        add("stability", "PPO failures (> 0.4): mostly oscillating, a fair amount drifting, few stuck",
            "osc > drift > stuck", ", ".join(f"{c} {v}" for c, v in shares.items()) + f" of {n_fail} (all marks)",
            (shares["oscillating"] > shares["drifting"] > shares["stuck"]) if n_fail else None, 9000,
            n_fail, "counts ordered osc > drift > stuck", int(last["mark"]))
    if not t_cppo.empty:
        worst = t_cppo["frac_gt_0.2"].max()
        add("stability", "C-PPO: no trajectory with error > 0.2 (or 0.4) at any mark", "0 (all marks)",
            f"max over marks {pct(worst)} (n={int(t_cppo['n'].min())} seeds, {int(t_cppo['trajectories'].sum())} "
            "trajectories)", worst == 0, 0, int(t_cppo["n"].min()), "every seed, every mark exactly 0",
            int(t_cppo["mark"].max()))

    # generalization
    gen_ep = int(pool.scale.get("generalization_episode", 0))
    for arm in pool.arms("generalization"):
        g = arm_rows(pool.general, arm) if not pool.general.empty else pool.general
        v = seed_fraction(g, lambda d: (d[names.FINAL_E_F] > FORCE_TOL) | (d[names.FINAL_E_X] > POSITION_TOL))
        miss = estimate(v, fraction=True)
        if arm.algo == "ppo_tc":
            add("generalization", "PPO: misses a threshold on most shifted trajectories",
                "most (> 50%, at 5000)", miss, criteria.above(miss, 0.5), 5000, miss.n,
                "the interval above 50% (reproduced), at or below it (not), else inconclusive", gen_ep,
                percent=True, seeds=v)
            if not g.empty:
                add("generalization", "PPO: largest errors on the shifted distribution", "~2.5 force, ~0.25 position",
                    f"{g[names.FINAL_E_F].max():.3g} force, {g[names.FINAL_E_X].max():.3g} position",
                    _within_factor(g[names.FINAL_E_F].max(), 2.5, 2) and _within_factor(g[names.FINAL_E_X].max(),
                                                                                         0.25, 2),
                    5000, g["seed"].nunique(), "both within a factor 2", gen_ep)
        elif arm.algo == "cppo":
            add("generalization", "C-PPO: misses a threshold on the shifted distribution",
                "8 of 8000, at 5000 (0.1%; the paper prints 0.01%)", miss, criteria.below(miss, 0.003), 5000,
                miss.n, "the interval below 0.3%, 3x the paper's 8 of 8000 (reproduced), at or above it (not), else "
                "inconclusive", gen_ep,
                percent=True, seeds=v)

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


def outcome_rows(pool: Pool) -> list[dict]:
    """The report's seed outcomes: per trained arm of the stability and terminal_constraint presets, which seeds
    reached the goal and which stopped (outcomes.CRITERION), at which mark."""
    table = outcomes_table(pool)
    rows = []
    for (algo, actor, critic, variant), g in table.groupby(["algo", "actor", "critic", "variant"], sort=False):
        row = {"arm": Arm(algo, int(actor), int(critic), variant).label, "seeds": len(g),
               "at mark": ", ".join(str(m) for m in sorted(g["mark"].unique()))}
        for outcome in OUTCOMES:
            seeds = g[g["outcome"] == outcome]
            row[outcome] = f"{len(seeds)}" + (f" (seed {', '.join(str(x) for x in seeds['seed'])})" if len(seeds)
                                              else "")
        row["final error > 0.4, per seed"] = ", ".join(f"{s}: {pct(v)}" for s, v in zip(g["seed"], g["frac_gt_0.4"],
                                                                                          strict=True))
        rows.append(row)
    return rows


def paper_in_spread_rows(pool: Pool) -> list[dict]:
    """Where the paper's one run (0.06 / 0.14 / 0.85% above 0.2 at 5000 / 6000 / 9000) falls among our seeds."""
    st = stability_table(pool, [a for a in pool.arms("stability") if a.algo == "ppo_tc"])
    rows = []
    for mark, paper in PAPER_GT_02:
        r = st[st["mark"] == mark]
        if r.empty:
            continue
        seeds = seeds_of(r.iloc[0]["frac_gt_0.2_per_seed"]).sort_values()
        below, above = int((seeds < paper).sum()), int((seeds > paper).sum())
        where = ("below every seed" if above == len(seeds) else "above every seed" if below == len(seeds) else
                 f"inside the seeds' range: {below} of {len(seeds)} seeds below it, {above} above")
        rows.append({"mark": mark, "paper (one run)": pct(paper),
                     "ours, each seed (sorted)": ", ".join(f"{s}: {pct(v)}" for s, v in seeds.items()),
                     "median": pct(float(seeds.median())), "range": f"{pct(seeds.min())} .. {pct(seeds.max())}",
                     "the paper's run": where})
    return rows


def partial_rows(pool: Pool) -> list[dict]:
    """The unfinished cells an --partial report read: how far each got and the marks its evaluation holds."""
    rows = []
    marks = {}
    for df in (pool.eval, pool.general):
        if not df.empty:
            for cell, g in df.groupby("cell"):
                marks[cell] = sorted(int(m) for m in g[names.EVAL_MARK].unique())
    for cell, episodes in sorted(pool.partial.items()):
        rows.append({"cell": Path(cell).name, "training episodes reached": episodes,
                     "evaluation marks held": ", ".join(map(str, marks.get(cell, []))) or "none yet"})
    return rows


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
             "`not run at this scale`, ours shown all the same. Intervals are clipped to what the quantity can "
             "take (a return's to <= 0, a fraction's to [0, 1]). A verdict judges the interval, not the point "
             "(peglab.aggregate.criteria): `reproduced` when all of it satisfies the claim, `not reproduced` when "
             "none of it does, `inconclusive` in between (more seeds would decide). "
             f"Verdicts: {', '.join(f'{v} {k}' for k, v in sorted(counts.items()))}.\n",
             *([f"**Partial**: read with `--partial` while {len(pool.partial)} cells were unfinished; their rows "
                "up to the last one written are in the numbers (unverified: a cell's tables get their checksum when "
                f"it is done). Claims the paper makes past episode {pool.episodes} (the fewest any trained cell "
                "reached) read `not reached yet`.\n", _md_table(partial_rows(pool))] if pool.partial else []),
             "## Claims (SPEC §5, and the audit)",
             _md_table([{"experiment": c.experiment, "claim": c.claim, "paper": c.paper, "ours": c.ours,
                         "at episode": c.episode, "verdict": c.verdict, "criterion": c.criterion} for c in cl]),
             "## Seed outcomes",
             f"Criterion: {OUTCOME_CRITERION}. Where a seed did not reach the goal, each claim whose number changes "
             f"is given again over the seeds that did, labelled `{REACHED_ONLY}`.\n",
             _md_table(outcome_rows(pool)),
             *(["## The paper's single run among our seeds (fraction with final error > 0.2, ppo_tc)",
                _md_table(paper_in_spread_rows(pool))] if paper_in_spread_rows(pool) else []),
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
        read = [(a, s, st) for a, s, st in missing if pool.partial and st in PARTIAL_STATUSES]
        missing = [m for m in missing if m not in read]
        parts.append(f"- `{exp}`: {len(expected) - len(missing) - len(read)} of {len(expected)} cells done"
                     + ("; read unfinished (--partial): " + ", ".join(f"{a.label} seed {s} ({st})" for a, s, st in read)
                        if read else "")
                     + ("; not in the numbers: " + ", ".join(f"{a.label} seed {s} ({st})" for a, s, st in missing)
                        if missing else "") + f"; figure `{exp}.png` / `.pdf`, data `{exp}.csv`\n")
    path = out / REPORT_FILE
    atomic_write(path, "\n".join(p.strip("\n") + "\n" for p in parts))
    return path
