"""stability (the paper's V-E-1): ppo_tc and C-PPO at 3x32, the stability test (final error above 0.4 / 0.2 on the
training distribution) at every `scale.eval_marks`. Paper (one run): PPO's fraction above 0.2 is 0.06 / 0.14 /
0.85% at 5000 / 6000 / 9000 and grows with training, its failures mostly oscillating; C-PPO never fails."""

from __future__ import annotations

from pathlib import Path

from peglab.aggregate import criteria
from peglab.aggregate.claims import NO_DATA, NOT_RUN, NOT_YET, WITHIN, Claims
from peglab.aggregate.criteria import NOT_REPRODUCED
from peglab.aggregate.data import Pool
from peglab.aggregate.markdown import md_table
from peglab.aggregate.plots import knobs_figure, stability_figure
from peglab.aggregate.stats import Estimate, wilson
from peglab.aggregate.tables import (
    FAILURE_CLASSES,
    KNOBS_CSV,
    PAPER_GT_02,
    estimate,
    final_returns,
    knobs_rows,
    pct,
    seeds_of,
    stability_table,
)

NAME = "stability"
PAPER_SECTION = "V-E-1"  # the paper's section: the report walks the experiments in this order


def figures(pool: Pool, out: Path) -> list[Path]:
    paths, _ = stability_figure(pool, out, pool.arms(NAME))
    return paths + knobs_figure(pool, out, pool.arms(NAME))


def claims(pool: Pool, c: Claims) -> None:
    arms = pool.arms(NAME)
    marks = list(pool.scale.get("eval_marks", []))
    table = stability_table(pool, arms)
    ppo_arm, cppo_arm = (next((a for a in arms if a.algo == name), None) for name in ("ppo_tc", "cppo"))
    for arm, target in ((ppo_arm, -100.0), (cppo_arm, -70.0)):
        if arm is None:
            continue
        v = final_returns(pool, arm)
        e = estimate(v)
        c.add(NAME, f"{arm.label}: final training return", paper=f"~{target:.0f}", ours=e,
              ok=criteria.within_factor(e, target, 2), needs=9000, criterion=WITHIN.format(2), episode=c.episodes,
              seeds=v)
    t_ppo = table[table["algo"] == "ppo_tc"] if not table.empty else table
    t_cppo = table[table["algo"] == "cppo"] if not table.empty else table
    if not t_ppo.empty:
        last = t_ppo.sort_values("mark").iloc[-1]
        est = Estimate(last["frac_gt_0.4"], last["frac_gt_0.4_lo"], last["frac_gt_0.4_hi"], int(last["n"]))
        c.add(NAME, "PPO: fraction with error > 0.4 at the last mark", paper="< 0.5% (at 9000), > 0", ours=est,
              ok=NOT_REPRODUCED if last["failures_gt_0.4"] == 0 else criteria.below(est, 0.005), needs=9000,
              criterion="the interval below 0.5% and at least one failing trajectory (reproduced); the interval at "
              "or above 0.5%, or no failure at all (not); else inconclusive", episode=int(last["mark"]),
              percent=True, seeds=seeds_of(last["frac_gt_0.4_per_seed"]))
        for mark, paper in PAPER_GT_02:
            row = t_ppo[t_ppo["mark"] == mark]
            claim = f"PPO: fraction with error > 0.2 at episode {mark}"
            if row.empty:  # this scale does not evaluate at the paper's mark, or has not got there yet
                c.note(NAME, claim, paper=pct(paper), ours=f"no evaluation at {mark} (marks {marks})",
                       verdict=NOT_RUN if mark not in marks else NOT_YET if c.episodes < mark else NO_DATA,
                       criterion=WITHIN.format(3), episode=mark)
                continue
            r = row.iloc[0]
            est = Estimate(r["frac_gt_0.2"], r["frac_gt_0.2_lo"], r["frac_gt_0.2_hi"], int(r["n"]))
            c.add(NAME, claim, paper=pct(paper), ours=est, ok=criteria.within_factor(est, paper, 3), needs=mark,
                  criterion=WITHIN.format(3), episode=mark, percent=True, seeds=seeds_of(r["frac_gt_0.2_per_seed"]))
        first = t_ppo.sort_values("mark").iloc[0]
        before, after = seeds_of(first["frac_gt_0.2_per_seed"]), seeds_of(last["frac_gt_0.2_per_seed"])
        both = before.index.intersection(after.index)  # a seed evaluated at one mark only cannot be paired
        verdict, diff, (pos, nonzero, p) = criteria.grows(before[both], after[both])
        pooled = "; ".join(f"{int(r['mark'])}: "
                           f"{wilson(int(r['failures_gt_0.2']), int(r['trajectories'])).format(percent=True)}"
                           for _, r in t_ppo.sort_values("mark").iterrows())
        c.add(NAME, "PPO: the fraction > 0.2 grows with training", paper="grows (4000 -> 9000)",
              ours=f"{pct(first['frac_gt_0.2'])} at {first['mark']} -> {pct(last['frac_gt_0.2'])} at "
              f"{last['mark']}; paired difference {diff.format(percent=True)}, {pos} seeds up, {nonzero - pos} "
              f"down, {diff.n - nonzero} unchanged (sign test p = {p:.2g}); pooled over seeds (Wilson) {pooled}",
              ok=verdict, needs=9000, n=diff.n, criterion=criteria.GROWS, episode=int(last["mark"]))
        n_fail = int(t_ppo["failures_gt_0.4"].sum())
        shares = {cls: int(t_ppo[cls].sum()) for cls in FAILURE_CLASSES}
        c.add(NAME, "PPO failures (> 0.4): mostly oscillating, a fair amount drifting, few stuck",
              paper="osc > drift > stuck",
              ours=", ".join(f"{cls} {v}" for cls, v in shares.items()) + f" of {n_fail} (all marks)",
              ok=(shares["oscillating"] > shares["drifting"] > shares["stuck"]) if n_fail else None, needs=9000,
              n=n_fail, criterion="counts ordered osc > drift > stuck", episode=int(last["mark"]))
    if not t_cppo.empty:
        worst = t_cppo["frac_gt_0.2"].max()
        c.add(NAME, "C-PPO: no trajectory with error > 0.2 (or 0.4) at any mark", paper="0 (all marks)",
              ours=f"max over marks {pct(worst)} (n={int(t_cppo['n'].min())} seeds, "
              f"{int(t_cppo['trajectories'].sum())} trajectories)", ok=worst == 0, needs=0,
              n=int(t_cppo["n"].min()), criterion="every seed, every mark exactly 0", episode=int(t_cppo["mark"].max()))


def paper_in_spread_rows(pool: Pool) -> list[dict]:
    """Where the paper's one run (0.06 / 0.14 / 0.85% above 0.2 at 5000 / 6000 / 9000) falls among our seeds."""
    st = stability_table(pool, [a for a in pool.arms(NAME) if a.algo == "ppo_tc"])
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


def report(pool: Pool) -> list[str]:
    """The stability arms' sections of report.md: the paper's one run among our seeds, the policies as
    controllers."""
    parts = []
    spread = paper_in_spread_rows(pool)
    if spread:
        parts += ["## The paper's single run among our seeds (fraction with final error > 0.2, ppo_tc)",
                  md_table(spread)]
    parts.append("## The stability arms' policies, read as controllers")
    if pool.knobs.empty:
        parts.append("Not drawn: no `knobs.csv` in the sweep folder (`peglab knobs <sweep folder>` writes it; `make "
                     "reproduce-paper` runs it).\n")
    else:
        parts += ["Figure `knobs_stability.png` / `.pdf`, data `" + KNOBS_CSV + "` (each seed's value in "
                  "`per_seed`): `peglab knobs` reads every checkpoint's deterministic policy at the goal (e = 0, "
                  "sigma = 0): its gains du/de and du/dsigma, its action there, the exploration std, and C-PPO's "
                  "gain knobs m. Means over seeds:\n", md_table(knobs_rows(pool, pool.arms(NAME)))]
    return parts
