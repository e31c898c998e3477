"""overfitting (the paper's V-E-3): PPO (ppo_tc) and C-PPO at 3x32 ... 3x512 and 3x512/3x32. Paper: PPO collapses
from 3x256 on (after rising to ~-100, near episode 2000); C-PPO is unstable at 3x512/3x512 but learns with a
3x32 critic; PPO fails there too.

Each claim is judged per seed on its own curve (peglab.aggregate.curve_rules: collapse, unstable learning, learns
against the same algorithm's 3x32 control), then over the seeds: reproduced when every seed read does what the
paper says, not reproduced when none does, else inconclusive, with the count of seeds beside it. The figure sets
each arm's per-seed curves beside what the stability test and the audit found at each mark: does the audit see
the instability before the return collapses?"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from peglab import names
from peglab.aggregate import curve_rules as rules
from peglab.aggregate.claims import NOT_RUN, Claims
from peglab.aggregate.criteria import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED
from peglab.aggregate.data import Arm, Pool
from peglab.aggregate.tables import arm_rows, audit_table
from peglab.schema.costs import queued_arm_hours
from peglab.schema.presets import net_option

NAME = "overfitting"
PAPER_SECTION = "V-E-3"  # the paper's section: the report walks the experiments in this order
NEEDS = 3000  # the paper's claims sit at ~2000 episodes; a collapse there must also be held (COLLAPSE_HOLD)
CURVE_CSV_COLUMNS = ["arm", "algo", "actor", "critic", "seed", "episode", "batch_mean", "smoothed"]
SEED_COLUMNS = ["arm", "algo", "actor", "critic", "seed", "episodes", "collapsed", "onset", "best", "best_episode",
                "final", "drops", "unstable", "mark", "det_return", "frac_gt_0.2", "learns", "verdict"]


@dataclass(frozen=True)
class SeedResult:
    seed: int
    curve: pd.DataFrame  # curve_rules.smoothed
    verdict: rules.CurveVerdict
    marks: pd.DataFrame  # per evaluation mark (index): det_return, frac (> 0.2), on the train distribution
    learns: bool | None = None  # at the last mark, against the control (`with_learns`)

    @property
    def mark(self) -> int | None:
        return int(self.marks.index[-1]) if len(self.marks) else None

    @property
    def det_return(self) -> float:
        return float(self.marks["det_return"].iloc[-1]) if len(self.marks) else np.nan

    @property
    def frac(self) -> float:
        return float(self.marks["frac"].iloc[-1]) if len(self.marks) else np.nan


def seed_results(pool: Pool, arm: Arm) -> list[SeedResult]:
    """Each seed of `arm` read: its smoothed curve, the curve's verdict, its last mark's test numbers."""
    cu = arm_rows(pool.curve, arm)
    if cu.empty:
        return []
    cu = cu[cu["metric"] == names.TRAIN_RETURN]
    ev = arm_rows(pool.eval, arm)
    ev = ev[ev[names.DISTRIBUTION] == "train"] if not ev.empty else ev
    out = []
    for seed, g in cu.groupby("seed"):
        curve = rules.smoothed(g)
        e = ev[ev["seed"] == seed] if not ev.empty else ev
        marks = pd.DataFrame({"det_return": e.groupby(names.EVAL_MARK)[names.RETURN_TRAIN_HORIZON].mean(),
                              "frac": (e[names.FINAL_ERROR] > 0.2).groupby(e[names.EVAL_MARK]).mean()}
                             ) if not e.empty else pd.DataFrame(columns=["det_return", "frac"])
        out.append(SeedResult(int(seed), curve, rules.judge(curve), marks.sort_index()))
    return out


def with_learns(results: list[SeedResult], control: list[SeedResult]) -> list[SeedResult]:
    """`learns` of each seed against the control's seeds at the same mark."""
    out = []
    for r in results:
        ctl = [c for c in control if c.mark == r.mark and not np.isnan(c.det_return)]
        ok = rules.learned(-r.det_return, r.frac, [-c.det_return for c in ctl], [c.frac for c in ctl])
        out.append(SeedResult(r.seed, r.curve, r.verdict, r.marks, ok))
    return out


def control_of(arm: Arm) -> Arm:
    return Arm(arm.algo, 32, 32, arm.variant)


def arm_results(pool: Pool, arm: Arm) -> list[SeedResult]:
    return with_learns(seed_results(pool, arm), seed_results(pool, control_of(arm)))


# ------------------------------------------------------------------------------------------------ the claims
COLLAPSES, NO_COLLAPSE, UNSTABLE, LEARNS, FAILS = "collapses", "no collapse", "unstable", "learns", "fails"
EXPECT_RULE = {COLLAPSES: rules.COLLAPSE_RULE, NO_COLLAPSE: f"no collapse ({rules.COLLAPSE_RULE})",
               UNSTABLE: rules.UNSTABLE_RULE, LEARNS: f"no collapse, and {rules.LEARNS_RULE}",
               FAILS: f"a collapse, or not: {rules.LEARNS_RULE}"}
CLAIMS = ((Arm("ppo_tc", 256, 256), COLLAPSES, "PPO 3x256 collapses (after rising to ~-100)"),
          (Arm("ppo_tc", 32, 32), NO_COLLAPSE, "PPO 3x32 (the control) does not collapse"),
          (Arm("ppo_tc", 512, 512), COLLAPSES, "PPO 3x512 collapses"),
          (Arm("cppo", 512, 512), UNSTABLE, "C-PPO 3x512/3x512 learns unstably"),
          (Arm("cppo", 256, 256), LEARNS, "C-PPO 3x256 learns (no collapse)"),
          (Arm("cppo", 512, 32), LEARNS, "C-PPO 3x512/3x32 learns (no collapse)"),
          (Arm("ppo_tc", 512, 32), FAILS, "PPO 3x512/3x32 fails"))


def meets(r: SeedResult, expect: str) -> bool | None:
    """Does this seed do what the paper says (None: not decided yet, a collapse under way or no control)?"""
    v = r.verdict
    if expect == COLLAPSES:
        return v.collapsed
    if expect == NO_COLLAPSE:  # undecided until the seed has learned (a curve that never rose cannot fall)
        return None if v.collapsed is None or not v.learned_first else not v.collapsed
    if expect == UNSTABLE:
        return v.unstable or (None if v.collapsed is None else False)
    if v.collapsed is None or r.learns is None:
        return True if expect == FAILS and v.collapsed else None
    learns = not v.collapsed and r.learns
    return learns if expect == LEARNS else not learns


def over_seeds(met: list[bool | None]) -> str | None:
    """Reproduced when every seed meets the claim, not reproduced when none does, else inconclusive."""
    if not met:
        return None
    if all(m is True for m in met):
        return REPRODUCED
    if all(m is False for m in met):
        return NOT_REPRODUCED
    return INCONCLUSIVE


def seed_text(r: SeedResult) -> str:
    test = (f"; mark {r.mark}: deterministic {r.det_return:.0f}, > 0.2 on {100 * r.frac:.3g}%"
            + ("" if r.learns is None else f", {'learns' if r.learns else 'does not learn'} vs 3x32")
            if r.mark is not None else "")
    return f"s{r.seed}: {r.verdict.text()}{test}"


def claims(pool: Pool, c: Claims) -> None:
    (variant,) = pool.variants
    trained = {(a.algo, a.actor, a.critic) for a in pool.arms(NAME)}  # the grid, or the scale's `scale.arms`
    for base, expect, text in CLAIMS:
        arm = Arm(base.algo, base.actor, base.critic, variant)
        results = arm_results(pool, arm)
        met = [meets(r, expect) for r in results]
        criterion = f"per seed: {EXPECT_RULE[expect]}; over seeds: all (reproduced), none (not), else inconclusive"
        if results:
            ours = f"{sum(m is True for m in met)} of {len(met)} seeds: " + "; ".join(map(seed_text, results))
        elif NAME not in pool.scale.get("presets", [NAME]):
            ours = "preset not run at this scale (scale.presets)"
        elif (arm.algo, arm.actor, arm.critic) not in trained:  # judged all the same where its cells are there
            c.note(NAME, text, paper=expect, ours=not_trained(pool.scale, arm), verdict=NOT_RUN,
                   criterion=criterion, episode=0)
            continue
        else:
            ours = "n/a"
        reached = arm_reached(pool, arm)
        read = {r.seed for r in results}
        unread = bool(pool.partial) and any(a == arm and s not in read for a, s in pool.expected(NAME))
        c.add(NAME, text, paper=expect, ours=ours, ok=over_seeds(met), needs=NEEDS, n=len(results),
              criterion=criterion, episode=reached, reached=0 if unread else reached)


def not_trained(scale: dict, arm: Arm) -> str:
    """What a claim says of an arm its scale's `scale.arms` leaves out: what training it would cost, and how."""
    seeds, name = list(scale.get("seeds") or []), scale.get("name", "<scale>")
    hours = queued_arm_hours(scale, arm, len(seeds))
    return (f"{arm.label} is not in scale.arms (not trained at scale={name}): ~{hours:.1f} CPU-hours for seeds "
            f"{seeds} by `peglab reproduce`'s cost model; to train it, add "
            f"`{arm.algo}:{net_option(arm.actor, arm.critic)}` to scale.arms in conf/scale/{name}.yaml and rerun "
            f"`make reproduce-paper SCALE={name}`")


def arm_reached(pool: Pool, arm: Arm) -> int:
    """The episodes every seed of the arm read has reached (at most the scale's; the pool's where it has none):
    an arm done while others still run is judged on its own cells, once every seed the scale plans for it is
    there (`claims`: a run under way with a planned seed not started yet waits for it)."""
    curve = arm_rows(pool.curve, arm) if not pool.curve.empty else pool.curve
    if curve.empty:
        return pool.episodes
    return min(int(pool.scale.get("episodes", 0)), int(curve.groupby("seed")["episodes"].max().min()))


# ------------------------------------------------------------------------------------------------ the figure
def seed_table(results: dict[Arm, list[SeedResult]]) -> pd.DataFrame:
    """One row per arm and seed read: the curve's verdict and the last mark's test numbers."""
    rows = []
    for arm, per_seed in results.items():
        for r in per_seed:
            v = r.verdict
            rows.append({"arm": arm.label, "algo": arm.algo, "actor": arm.actor, "critic": arm.critic,
                         "seed": r.seed, "episodes": v.episodes, "collapsed": v.collapsed, "onset": v.onset,
                         "best": v.best, "best_episode": v.best_episode, "final": v.final, "drops": len(v.drops),
                         "unstable": v.unstable, "mark": r.mark, "det_return": r.det_return, "frac_gt_0.2": r.frac,
                         "learns": r.learns, "verdict": v.text()})
    return pd.DataFrame(rows, columns=SEED_COLUMNS)


def _label(v: rules.CurveVerdict) -> str:
    head = ("collapsed" if v.collapsed else "collapsing" if v.collapsed is None else
            "no collapse" if v.learned_first else "not learned")
    return head + (", unstable" if v.unstable and not v.collapsed else "")


def figures(pool: Pool, out: Path) -> list[Path]:
    from peglab.aggregate.plots import _plot, _save, _title

    plt = _plot()
    results = {arm: arm_results(pool, arm) for arm in pool.arms(NAME)}
    arms = [a for a, per_seed in results.items() if per_seed]
    audit = audit_table(pool)
    curve_rows = []
    n = max(1, len(arms))
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.5 * n), squeeze=False, gridspec_kw={"width_ratios": [2.2, 1]})
    for (ax, fx), arm in zip(axes, arms, strict=False):
        for i, r in enumerate(results[arm]):
            color, v = f"C{i}", r.verdict
            ax.plot(r.curve["episode"], -r.curve["batch_mean"], color=color, lw=0.4, alpha=0.25)
            ax.plot(r.curve["episode"], -r.curve["smoothed"], color=color, lw=1.4, label=f"seed {r.seed}: {_label(v)}")
            if not np.isnan(v.onset):
                ax.plot([v.onset], [-float(np.interp(v.onset, r.curve["episode"], r.curve["smoothed"]))],
                        marker="x", color=color, ms=8, mew=2)
            ax.plot([v.best_episode], [-v.best], marker="o", mfc="none", color=color, ms=6)
            curve_rows += [{"arm": arm.label, "algo": arm.algo, "actor": arm.actor, "critic": arm.critic,
                            "seed": r.seed, **p} for p in r.curve.to_dict("records")]
            if len(r.marks):
                ax.plot(r.marks.index, -r.marks["det_return"], color=color, ls="--", marker="s", ms=4, lw=0.8)
                fx.plot(r.marks.index, 100 * r.marks["frac"], color=color, marker="o", lw=1)
            a = audit[(audit["arm"] == arm.label) & (audit["seed"] == r.seed)
                      & (audit["distribution"] == "train")] if not audit.empty else audit
            if not a.empty:
                fx.plot(a["mark"], 100 * a["predicted"], color=color, marker="^", mfc="none", ls=":", lw=1)
        for panel in (ax, fx):  # the scale's whole budget, so that a partial run shows how far it got
            panel.set_xlim(0, max(pool.episodes, int(pool.scale.get("episodes", 0))) * 1.02)
        ax.set_yscale("log")
        ax.set_title(f"{arm.label}: cost per episode (-return, log)", fontsize=8)
        ax.legend(fontsize=6, loc="upper right")
        fx.set_title(f"{arm.label}: % of test trajectories > 0.2 (o) and audit's % unstable or no eq. (^)",
                     fontsize=7)
        fx.set_ylim(-2, max(5.0, fx.get_ylim()[1]))  # a panel of zeros still shows its scale
        if not fx.lines:
            fx.text(0.5, 0.5, "no evaluation mark reached yet", transform=fx.transAxes, ha="center", fontsize=7)
    axes[-1][0].set_xlabel("training episode")
    axes[-1][1].set_xlabel("evaluation mark (episode)")
    if not arms:
        axes[0][0].text(0.5, 0.5, "no cells yet", transform=axes[0][0].transAxes, ha="center")
    _title(fig, f"{NAME}: each seed's training cost (thin: per batch; bold: its {rules.SMOOTH_EPISODES}-episode "
                "trailing mean; o its best, x a collapse's onset) and its deterministic policy's at the marks "
                "(dashed squares); right: the stability test (o) and the audit (^) at each mark")
    pd.DataFrame(curve_rows, columns=CURVE_CSV_COLUMNS).to_csv(out / f"{NAME}.csv", index=False)
    seed_table(results).to_csv(out / f"{NAME}_seeds.csv", index=False)
    return _save(fig, out, NAME)
