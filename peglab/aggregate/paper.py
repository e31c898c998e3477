"""The paper's claims and the report of a sweep folder: claims.csv and report.md, beside the figures (plots.py)
drawn from the tables (tables.py; its docstring gives the statistics).

Each claim of the paper (V-D, V-E) has its number, ours (mean [95% interval] (n seeds)), the episode ours was measured
at, the criterion and a verdict: `reproduced` / `not reproduced` / `inconclusive` by the criterion, which judges
the interval, never the point (criteria.py); `not run at this scale` when the scale's training budget is below
the episode the paper reports the claim at (ours is still shown, at our last mark); `not reached yet` when an
unfinished sweep read with --partial has not got there; `no data` when its cells are missing. Where a seed did
not reach the goal (outcomes.py), a claim whose number changes is given again over the seeds that did.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pandas as pd

from peglab import names
from peglab.aggregate.claims import NO_DATA, Claim, Claims
from peglab.aggregate.confusion import CONFUSION_CSV, confusion_summary, confusion_table
from peglab.aggregate.criteria import NOT_REPRODUCED, REPRODUCED
from peglab.aggregate.data import PARTIAL_STATUSES, Arm, Pool
from peglab.aggregate.experiments import EXPERIMENTS
from peglab.aggregate.markdown import md_table
from peglab.aggregate.metrics import metrics_doc, metrics_rows
from peglab.aggregate.outcomes import CRITERION as OUTCOME_CRITERION
from peglab.aggregate.outcomes import OUTCOMES, REACHED
from peglab.aggregate.plots import audit_figure
from peglab.aggregate.tables import (
    AUDIT_CRITERION,
    AUDIT_CSV,
    AUDIT_SHARE,
    audit_summary,
    audit_table,
    outcomes_table,
    pct,
    pi_rows,
)
from peglab.cells.identity import label
from peglab.schema import budget
from peglab.schema.presets import evaluates_checkpoints

REPORT_FILE = "report.md"
CLAIMS_FILE = "claims.csv"


def audit_claims(pool: Pool) -> list[Claim]:
    """'The audit predicts the rollouts' failures', for the trained policies and for the PI baseline."""
    table = audit_table(pool)
    episodes = pool.episodes
    out = []
    for source_pick, text in ((lambda t: t["source"] != names.PI_SOURCE, "trained policies"),
                              (lambda t: t["source"] == names.PI_SOURCE,
                                                                                    "the PI baseline")):
        t = table[source_pick(table)] if not table.empty else table
        n = len(t)
        share = float(t["agree"].mean()) if n else math.nan
        pick = t[~t["agree"].astype(bool)] if n and not t["agree"].all() else t  # the worst of those that disagree
        gap = pd.concat([(pick["frac_gt_0.2"] - pick["predicted"]).abs(),
                         (pick["frac_gt_0.4"] - pick["predicted_gt_0.4"]).abs().fillna(0)], axis=1).max(axis=1)
        worst = pick.loc[gap.idxmax()] if n else None
        which = " of those that do not" if len(pick) < n else ""
        both = n and worst["predicted_gt_0.4"] == worst["predicted_gt_0.4"]  # a threshold of 0.4 compared too
        agree = int(t["agree"].sum()) if n else 0
        ours = (f"{agree} of {n} points agree ({share:.1%}; train {int((t['distribution'] == 'train').sum())}, shifted "
                f"{int((t['distribution'] == 'shifted').sum())}); largest gap{which}: {worst['arm']} seed "
                f"{worst['seed']} at {worst['mark']} ({worst['distribution']}): predicted "
                f"{pct(worst['predicted'])}" + (f" / {pct(worst['predicted_gt_0.4'])}" if both else "")
                + f", measured {pct(worst['frac_gt_0.2'])}" + (f" / {pct(worst['frac_gt_0.4'])} (> 0.2 / > 0.4)"
                                                              if both else " (> 0.2)")
                if n else "no audited evaluation")
        verdict = NO_DATA if not n else REPRODUCED if share >= AUDIT_SHARE else NOT_REPRODUCED
        out.append(Claim("audit", f"the audit predicts the rollouts' failures ({text})",
                         "no claim of the paper (peglab's audit); checked on a C-PPO-form actor at its largest "
                         "gains, shifted dynamics, 2000 episodes: 0.150 predicted, 0.135 measured",
                         ours, verdict, AUDIT_CRITERION,
                         share, math.nan, math.nan, n, "", int(t["mark"].max()) if n else episodes))
    return out


# ------------------------------------------------------------------------------------------------ claims
REACHED_ONLY = "[seeds that reached the goal]"


def claims(pool: Pool) -> list[Claim]:
    """The paper's claims (V-D, V-E), once per variant (each prefixed with its variant where the folder has several).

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
    """Every experiment's claims (EXPERIMENTS, in order), then the audit's, for a pool of one variant."""
    c = Claims(pool)
    for exp in EXPERIMENTS.values():
        exp.claims(pool, c)
    return c.rows + audit_claims(pool)


def write_paper(pool: Pool, out: Path, note: str = "") -> list[Path]:
    """Every experiment's figures and their CSVs, the audit's, claims.csv and report.md under `out` (`note`: a
    paragraph under its title, e.g. the link to arms.md); returns the paths written."""
    written: list[Path] = []
    for exp in EXPERIMENTS.values():
        written += exp.figures(pool, out)
    paths, _ = audit_figure(pool, out)
    written += paths
    cl = claims(pool)
    columns = [f.name for f in dataclasses.fields(Claim)]
    pd.DataFrame([c.__dict__ for c in cl], columns=columns).to_csv(out / CLAIMS_FILE, index=False)
    written.append(out / CLAIMS_FILE)
    written.append(write_report(pool, out, cl, note))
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


def write_report(pool: Pool, out: Path, cl: list[Claim], note: str = "") -> Path:
    from peglab.cells.store import atomic_write

    sc = pool.scale
    counts: dict[str, int] = {}
    for c in cl:
        counts[c.verdict] = counts.get(c.verdict, 0) + 1
    common = label(pool.common)
    table = metrics_rows(pool)
    parts = [f"# peglab report: {out}\n", *([note + "\n"] if note else []),
             *([f"Every cell here overrides its groups' defaults with `{common}`.\n"] if common else []),
             f"Scale `{sc.get('name')}`: {sc.get('episodes')} training episodes per cell, evaluation at "
             f"{sc.get('eval_marks')} on {sc.get('eval_trajectories')} trajectories, seeds {sc.get('seeds')}, "
             f"generalisation at episode {sc.get('generalization_episode')}. The paper: 9000 episodes, 8000 "
             f"trajectories, 5 seeds, generalisation at 5000.{budget.sentence(pool.wide)}\n",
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
                "reached) read `not reached yet`.\n", md_table(partial_rows(pool))] if pool.partial else []),
             "## Claims (the paper's, and the audit's)",
             md_table([{"experiment": c.experiment, "claim": c.claim, "paper": c.paper, "ours": c.ours,
                         "at episode": c.episode, "verdict": c.verdict, "criterion": c.criterion} for c in cl]),
             "## Seed outcomes",
             f"Criterion: {OUTCOME_CRITERION}. Where a seed did not reach the goal, each claim whose number changes "
             f"is given again over the seeds that did, labelled `{REACHED_ONLY}`.\n",
             md_table(outcome_rows(pool)),
             "## The stability audit against the rollouts",
             "Figure `audit.png` / `.pdf`, data `" + AUDIT_CSV + "` (one row per cell, mark and distribution). "
             "The audit (docs/protocol.md in the peglab repository) predicts without a rollout, per (mu, goal) "
             "draw, the closed loop's own equilibrium near the goal, its error where it settles (or a failure "
             "where it is unstable or none is found), and so the fractions of draws whose final error exceeds 0.2 "
             "and 0.4 (`pred_gt_*`); the rollouts measure those fractions on their test trajectories (other "
             "draws of the same distribution). `eq_unstable` / `eq_missing` (the goal itself unstable or not an "
             "equilibrium) are diagnostics. "
             f"Criterion: {AUDIT_CRITERION}.\n",
             md_table(audit_summary(audit_table(pool))),
             "### Trajectory by trajectory",
             "Each test trajectory's prediction (from its own (mu, goal)) against its measured final error, "
             "pooled over seeds and marks (per point in `" + CONFUSION_CSV + "`): positive = error above the "
             "threshold; a false positive whose own tail oscillates did not settle (an oscillation whose last 5 "
             "steps sit under the threshold). Recall per kind counts the measured failures of each tail class "
             "that were predicted; a "
             "failure that ended on the command box's edge failed for a global reason (pinned against the box "
             "far from the goal) that an analysis of the goal's neighbourhood cannot see: it is counted apart, "
             "and `recall, local failures` leaves it out.\n",
             md_table(confusion_summary(confusion_table(pool))),
             *[part for exp in EXPERIMENTS.values() if hasattr(exp, "report") for part in exp.report(pool)],
             "## Metrics at each arm's last mark",
             f"Median over seeds [their range], per trained arm and distribution: {metrics_doc(table)} "
             "(peglab.aggregate.metrics; per cell and mark in results.csv).\n", md_table(table),
             "## PI baseline (algo=pi, no learning)", md_table(pi_rows(pool)),
             "## Cells"]
    for exp in EXPERIMENTS:
        expected = pool.expected(exp)
        statuses = [(arm, s, pool.status_of(arm, s, generalization=evaluates_checkpoints(exp))) for arm, s in expected]
        done = sum(st == names.DONE for _, _, st in statuses)
        if exp not in sc.get("presets", [exp]) and done < len(statuses):  # all done: run anyway (`--presets`)
            parts.append(f"- `{exp}`: preset not run at this scale (`scale.presets`): {done} of its "
                         f"{len(statuses)} cells are done as cells of the presets that ran and share them, in its "
                         f"figure `{exp}.png` / `.pdf`, data `{exp}.csv`; the others were not trained\n")
            continue
        missing = [(arm, s, st) for arm, s, st in statuses if st != names.DONE]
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
