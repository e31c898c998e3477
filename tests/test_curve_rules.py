"""The overfitting claims' curve rules (peglab.aggregate.curve_rules) on synthetic curves whose answer is known."""

import math

import numpy as np
import pandas as pd
import pytest

from peglab.aggregate import curve_rules as learning


def rows(cost_of_episode, episodes=3000, per_batch=16, noise=0.05, seed=0) -> pd.DataFrame:
    """Curve rows as a cell writes them: `per_batch` episodes end in each batch (one iteration), each with the
    return -cost(episode) times lognormal noise (a few percent, as a converged cell's episodes vary)."""
    rng = np.random.default_rng(seed)
    ep = np.arange(1, episodes + 1)
    cost = np.array([cost_of_episode(e) for e in ep]) * np.exp(noise * rng.standard_normal(episodes))
    return pd.DataFrame({"iteration": (ep - 1) // per_batch, "episodes": ep, "value": -cost})


def learn(e, start=9000.0, floor=150.0, rate=300.0):
    return floor + (start - floor) * math.exp(-e / rate)


def judge(cost_of_episode, **kw):
    return learning.judge(learning.smoothed(rows(cost_of_episode, **kw)))


def test_smoothed_is_one_point_per_batch_and_the_trailing_window_mean():
    r = pd.DataFrame({"iteration": [0, 0, 1, 1, 2, 2], "episodes": [1, 2, 3, 4, 5, 6],
                      "value": [-10.0, -20.0, -30.0, -40.0, -50.0, -60.0]})
    s = learning.smoothed(r, window=4)
    assert s["episode"].tolist() == [2, 4, 6]
    assert s["batch_mean"].tolist() == [-15.0, -35.0, -55.0]
    assert s["smoothed"].tolist() == [-15.0, -25.0, -45.0]  # (3..6] at 6: -30 -40 -50 -60 over 4


def test_a_curve_that_learns_and_stays_neither_collapses_nor_drops():
    v = judge(learn)
    assert v.collapsed is False and v.learned_first and v.drops == () and not v.unstable
    assert v.best == pytest.approx(-150, rel=0.05) and v.final == pytest.approx(-150, rel=0.05)


def test_a_rise_then_a_held_fall_is_a_collapse_at_its_onset():
    v = judge(lambda e: learn(e) if e < 2000 else 150 + 850 * min(1.0, (e - 2000) / 50))  # -150 -> -1000 at 2000
    assert v.collapsed is True and v.unstable
    assert 2000 <= v.onset <= 2100
    assert v.best == pytest.approx(-learn(2000), rel=0.05) and v.best_episode <= 2000
    assert "collapsed at" in v.text()


def test_a_fall_too_short_or_too_small_is_no_collapse():
    dip = judge(lambda e: 600 if 2000 <= e < 2150 else learn(e))  # 4x the cost, but only 150 episodes
    assert dip.collapsed is False and len(dip.drops) == 1 and not dip.unstable
    small = judge(lambda e: learn(e) * (1.6 if e >= 2000 else 1.0))  # held, but 1.6x < COLLAPSE_FACTOR
    assert small.collapsed is False


def test_a_curve_that_never_learned_cannot_collapse():
    v = judge(lambda e: 9000 - e * 0.5 + (4000 if e > 2000 else 0))  # never below half its start
    assert v.collapsed is False and not v.learned_first and "not learned" in v.text()


def test_a_fall_at_the_end_not_yet_held_is_pending():
    v = judge(lambda e: learn(e) if e < 2900 else 1000, episodes=3000)
    assert v.collapsed is None and 2900 <= v.onset <= 2950 and "not yet held" in v.text()


def test_repeated_drops_are_unstable_learning():
    dips = [(1500, 1700), (2000, 2200), (2500, 2700)]
    v = judge(lambda e: 400 if any(a <= e < b for a, b in dips) else learn(e))
    assert v.collapsed is False and len(v.drops) == 3 and v.unstable


def test_noise_alone_makes_no_drop_over_many_seeds():
    for seed in range(20):
        v = judge(learn, noise=0.3, seed=seed)  # 30% per-episode noise, far more than a converged cell's
        assert v.collapsed is False and v.drops == (), seed


def test_learns_is_read_against_the_control():
    control_costs, control_fracs = [200.0, 240.0, 300.0], [0.0, 0.002, 0.004]
    assert learning.learned(450.0, 0.01, control_costs, control_fracs) is True  # 450 <= 2 x 240; 1% <= 1.4%
    assert learning.learned(500.0, 0.0, control_costs, control_fracs) is False  # cost above 2 x the median
    assert learning.learned(200.0, 0.02, control_costs, control_fracs) is False  # failures above 0.4% + 1 point
    assert learning.learned(200.0, 0.0, [], []) is None


def test_the_overfitting_claims_count_the_seeds_that_do_what_the_paper_says(tmp_path):
    """Synthetic cells at scale=workstation: PPO 3x256's seeds 0, 1 collapse at 2000, seed 2 does not; the 3x32
    control learns; C-PPO 3x512/3x32 learns as well as its control. The claims count the seeds per verdict."""
    from peglab import names
    from peglab.aggregate.claims import Claims
    from peglab.aggregate.criteria import INCONCLUSIVE, REPRODUCED
    from peglab.aggregate.data import Pool
    from peglab.aggregate.experiments import overfitting

    collapse = lambda e: learn(e) if e < 2000 else 1500  # noqa: E731
    arms = {("ppo_tc", 256, 256): [collapse, collapse, learn], ("ppo_tc", 32, 32): [learn] * 3,
            ("cppo", 512, 32): [learn] * 3, ("cppo", 32, 32): [learn] * 3}
    curves, evals = [], []
    for (algo, actor, critic), fns in arms.items():
        for seed, fn in enumerate(fns):
            curves.append(rows(fn, seed=seed).assign(algo=algo, actor=actor, critic=critic, seed=seed, variant="",
                                                     metric=names.TRAIN_RETURN))
            bad = fn is collapse
            evals.append(pd.DataFrame({names.EVAL_MARK: 3000, names.DISTRIBUTION: "train", "algo": algo,
                                       "actor": actor, "critic": critic, "seed": seed, "variant": "",
                                       names.RETURN_TRAIN_HORIZON: [-2000.0 if bad else -150.0] * 10,
                                       names.FINAL_ERROR: [0.5 if bad else 0.01] * 10}))
    pool = Pool(scale={"episodes": 3000, "presets": ["overfitting"], "seeds": [0, 1, 2]},
                curve=pd.concat(curves), eval=pd.concat(evals))
    c = Claims(pool)
    overfitting.claims(pool, c)
    by = {r.claim: r for r in c.rows}
    ppo = by["PPO 3x256 collapses (after rising to ~-100)"]
    assert ppo.verdict == INCONCLUSIVE and ppo.ours.startswith("2 of 3 seeds:") and ppo.n == 3
    assert "s0: collapsed at 20" in ppo.ours and "s2: no collapse" in ppo.ours
    assert by["PPO 3x32 (the control) does not collapse"].verdict == REPRODUCED
    cppo = by["C-PPO 3x512/3x32 learns (no collapse)"]
    assert cppo.verdict == REPRODUCED and "learns vs 3x32" in cppo.ours
    assert by["PPO 3x512 collapses"].verdict == "no data"
    paths = overfitting.figures(pool, tmp_path)
    assert [p.name for p in paths] == ["overfitting.png", "overfitting.pdf"]
    seeds = pd.read_csv(tmp_path / "overfitting_seeds.csv")
    assert len(seeds) == 12 and seeds[seeds.arm == "ppo_tc 3x256"]["collapsed"].tolist() == [True, True, False]


def test_an_arm_done_while_others_run_is_judged_on_its_own_cells():
    """A partial pool (--partial): ppo_tc 3x256's three seeds reached the scale's 3000 episodes, C-PPO 3x512/3x32's
    only 300. The pool as a whole has reached 300, but the PPO claim rests on its own cells: judged (not `not
    reached yet`), at episode 3000; C-PPO's waits."""
    from peglab import names
    from peglab.aggregate.claims import NOT_YET, Claims
    from peglab.aggregate.criteria import NOT_REPRODUCED
    from peglab.aggregate.data import Pool
    from peglab.aggregate.experiments import overfitting

    curves = [rows(learn, seed=s).assign(algo="ppo_tc", actor=256, critic=256, seed=s, variant="",
                                         metric=names.TRAIN_RETURN) for s in range(3)]
    curves += [rows(learn, seed=s, episodes=300).assign(algo="cppo", actor=512, critic=32, seed=s, variant="",
                                                        metric=names.TRAIN_RETURN) for s in range(2)]
    pool = Pool(scale={"episodes": 3000, "presets": ["overfitting"], "seeds": [0, 1, 2]}, curve=pd.concat(curves),
                partial={"cppo-a": 300, "cppo-b": 300}, reached=300)
    c = Claims(pool)
    overfitting.claims(pool, c)
    by = {r.claim: r for r in c.rows}
    ppo = by["PPO 3x256 collapses (after rising to ~-100)"]
    assert (ppo.verdict, ppo.episode) == (NOT_REPRODUCED, 3000) and ppo.ours.startswith("0 of 3 seeds:")
    cppo = by["C-PPO 3x512/3x32 learns (no collapse)"]
    assert (cppo.verdict, cppo.episode) == (NOT_YET, 300)


def test_an_arm_the_scale_does_not_train_reads_not_run_with_its_cost_and_command():
    """scale.arms leaves PPO 3x512 out: its claim reads `not run at this scale` with the cost model's CPU-hours
    and the entry to add, not `not reached yet` for ever; an arm of scale.arms with no cell yet is still waited
    for; an arm outside scale.arms whose cells are in the folder is judged on them."""
    from peglab import names
    from peglab.aggregate.claims import NOT_RUN, NOT_YET, Claims
    from peglab.aggregate.data import Pool
    from peglab.aggregate.experiments import overfitting
    from peglab.schema.costs import queued_arm_hours
    from peglab.schema.presets import Arm

    scale = {"name": "workstation", "episodes": 3000, "presets": ["overfitting"], "seeds": [0, 1, 2],
             "eval_marks": [1000, 1500, 2000, 3000], "eval_trajectories": 1000,
             "arms": ["ppo_tc:256", "ppo_tc:32", "cppo:512c32", "ppo_tc:512c32@0"]}
    curves = [rows(learn, seed=s, episodes=1000).assign(algo="cppo", actor=256, critic=256, seed=s, variant="",
                                                        metric=names.TRAIN_RETURN) for s in range(3)]
    pool = Pool(scale=scale, curve=pd.concat(curves), partial={"x": 1000}, reached=1000)
    c = Claims(pool)
    overfitting.claims(pool, c)
    by = {r.claim: r for r in c.rows}
    ppo512 = by["PPO 3x512 collapses"]
    hours = queued_arm_hours(scale, Arm("ppo_tc", 512, 512), 3)
    # by hand: 63.17 MFLOP an env-step (2 x 10 epochs x 3 158 528 multiply-adds) at 45 GFLOP/s over 0.9 of an
    # iteration, 4000 steps x 3000 episodes; 4 marks x 8 M rollout steps at 16 s a million over 1.69 compiled
    seed = 3000 * 4000 * 63.17056e6 / 45e9 / 0.9 + 4 * 8.0 * 16.0 / 1.69
    assert ppo512.verdict == NOT_RUN and hours == pytest.approx(3 * seed / 3600)
    assert ppo512.ours.startswith(f"ppo_tc 3x512 is not in scale.arms (not trained at scale=workstation): "
                                  f"~{hours:.1f} CPU-hours for seeds [0, 1, 2]")
    assert "add `ppo_tc:512` to scale.arms in conf/scale/workstation.yaml" in ppo512.ours
    assert by["C-PPO 3x512/3x512 learns unstably"].verdict == NOT_RUN  # cppo:512 is not in these arms either
    assert by["PPO 3x512/3x32 fails"].verdict == NOT_YET  # in scale.arms, no cell read yet
    cppo256 = by["C-PPO 3x256 learns (no collapse)"]  # not in scale.arms, but its cells are here
    assert cppo256.verdict != NOT_RUN and cppo256.ours.startswith("0 of 3 seeds:")


def test_a_run_under_way_waits_for_the_seeds_the_scale_plans_before_a_verdict():
    """scale.arms plans PPO 3x512/3x32's seeds 0 (first) and 1, 2 (later): with only seed 0 read, collapsed, its
    claim shows that seed but reads `not reached yet` while the run is under way (--partial), not `reproduced` on
    1 of 3; read without --partial (the run ended short of them), it is judged on the seed there."""
    from peglab import names
    from peglab.aggregate.claims import NOT_YET, Claims
    from peglab.aggregate.criteria import REPRODUCED
    from peglab.aggregate.data import Pool
    from peglab.aggregate.experiments import overfitting

    collapse = lambda e: learn(e) if e < 2000 else 1500  # noqa: E731
    curves = [rows(collapse).assign(algo="ppo_tc", actor=512, critic=32, seed=0, variant="",
                                    metric=names.TRAIN_RETURN)]
    scale = {"name": "workstation", "episodes": 3000, "presets": ["overfitting"], "seeds": [0, 1, 2],
             "eval_marks": [3000], "eval_trajectories": 100,
             "arms": ["ppo_tc:32", "ppo_tc:512c32@0", "ppo_tc:512c32@1+2"]}
    for partial, verdict in (({"cppo-x": 500}, NOT_YET), ({}, REPRODUCED)):
        pool = Pool(scale=scale, curve=pd.concat(curves), partial=partial, reached=500 if partial else None)
        c = Claims(pool)
        overfitting.claims(pool, c)
        fails = {r.claim: r for r in c.rows}["PPO 3x512/3x32 fails"]
        assert (fails.verdict, fails.episode) == (verdict, 3000), partial
        assert fails.ours.startswith("1 of 1 seeds: s0: collapsed at 20")


def test_a_pool_of_the_seeds_that_reached_the_goal_waits_for_no_dropped_seed():
    """The report gives a claim again over the seeds that reached the goal (`Pool.drop_seeds`): while the run is
    under way, that pool must not wait for the seed it left out on purpose. PPO 3x32's seeds 0 and 2 learned
    without a collapse, seed 1 was dropped: its claim reads `reproduced` on 2 of 2, not `not reached yet`."""
    from peglab import names
    from peglab.aggregate.claims import Claims
    from peglab.aggregate.criteria import REPRODUCED
    from peglab.aggregate.data import Pool
    from peglab.aggregate.experiments import overfitting

    curves = [rows(learn).assign(algo="ppo_tc", actor=32, critic=32, seed=s, variant="", metric=names.TRAIN_RETURN)
              for s in (0, 1, 2)]
    scale = {"name": "workstation", "episodes": 3000, "presets": ["overfitting"], "seeds": [0, 1, 2],
             "eval_marks": [3000], "eval_trajectories": 100, "arms": ["ppo_tc:32", "ppo_tc:512c32@0"]}
    pool = Pool(scale=scale, curve=pd.concat(curves), partial={"ppo_tc-net512c32-seed0": 500}, reached=500)
    stuck = pd.DataFrame([{"algo": "ppo_tc", "actor": 32, "critic": 32, "variant": "", "seed": 1}])
    for p, count in ((pool, "3 of 3"), (pool.drop_seeds(stuck), "2 of 2")):
        c = Claims(p)
        overfitting.claims(p, c)
        control = {r.claim: r for r in c.rows}["PPO 3x32 (the control) does not collapse"]
        assert control.verdict == REPRODUCED and control.ours.startswith(f"{count} seeds:"), control
    kept = pool.drop_seeds(stuck).expected("overfitting")
    assert [s for a, s in kept if (a.algo, a.actor) == ("ppo_tc", 32)] == [0, 2]
