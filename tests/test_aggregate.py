"""The paper aggregator on synthetic cells small enough to check by hand (no training)."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from peglab import names
from peglab.aggregate.__main__ import main as aggregate_main
from peglab.aggregate.cells import find_cells
from peglab.aggregate.claims import NOT_RUN
from peglab.aggregate.criteria import REPRODUCED
from peglab.aggregate.data import load_pool
from peglab.aggregate.paper import claims
from peglab.aggregate.tables import final_returns, pi_rows, stability_table
from peglab.cells.store import CellFiles
from peglab.schema.presets import preset_arms

SCALE = {"name": "tiny", "episodes": 20, "eval_marks": [10, 20], "eval_trajectories": 4, "seeds": [0, 1],
         "generalization_episode": 10, "checkpoint_marks": [10, 20]}


def make_cell(root, algo, seed, *, returns, errors, classes=None, job="cell", actor=32, critic=32, dist="train",
              duplicate_tail=None, audit=None, done=True, x_d=2.0, predicted=None, final_z=None, audit_extra=None):
    """A done cell written through the same CellFiles API the trainer uses (so checksums are real); done=False
    leaves it running, as a live sweep's cell is. Each trajectory's final |e_x| is its error / 10."""
    files = CellFiles(root)
    box = {} if final_z is None else {"env": {"u_x_clip": [1.0, 3.0], "u_z_clip": [-3.0, 1.0]}}  # z's edges
    files.prepare({"algo": {"name": algo}, "net": {"actor": actor, "critic": critic}, "seed": seed,
                   "scale": SCALE, "job": job, **box})
    files.start("cpu")
    rows = [(e, e * 100, e, names.TRAIN_RETURN, r) for e, r in enumerate(returns, start=1)]
    if duplicate_tail:  # a resumed run re-appends its last rows with the values it recomputed
        rows += [(e, e * 100, e, names.TRAIN_RETURN, r) for e, r in duplicate_tail]
    files.curve.append(rows)
    eval_rows = []
    for mark, errs in errors.items():
        for i, err in enumerate(errs):
            cls = (classes or {}).get((mark, i), "stuck")
            pred = ["", "", ""] if predicted is None else [predicted[mark][i], "stable", 0.9]
            z = "" if final_z is None else final_z.get((mark, i), 0.0)
            eval_rows.append([mark, dist, i, err, err / 10, err, -10.0 * (1 + err), -20.0, 0.04, 0.04, 1, 1, 15,
                              x_d, -1.0, 2.0, 0.5, cls, "", z, *pred])
    files.eval.append(eval_rows)
    if audit:  # {(mark, distribution): (eq_unstable, eq_missing)} over 1000 draws
        files.audit.append((m, d, metric, v, 1000) for (m, d), pair in audit.items()
                           for metric, v in zip(("eq_unstable", "eq_missing"), pair, strict=True))
    if audit_extra:  # {(mark, distribution, metric): value} over 1000 draws, e.g. the predicted pred_gt_*
        files.audit.append((m, d, metric, v, 1000) for (m, d, metric), v in audit_extra.items())
    if done:
        files.mark_done({"episodes": len(returns)})


@pytest.fixture
def pool_dir(tmp_path):
    sweep = tmp_path / "paper" / "tiny"
    ten = [-100.0] * 10
    # ppo_tc seed 0: 1 of 4 above 0.4 (oscillating) and 2 of 4 above 0.2 at mark 20; a resumed duplicate of
    # episodes 19-20 whose last copy (-50, -30) must win; seed 1: every trajectory settled
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=ten + [-90.0] * 8 + [-999.0, -999.0],
              errors={10: [0.1, 0.1, 0.1, 0.1], 20: [0.5, 0.1, 0.3, 0.05]}, classes={(20, 0): "oscillating"},
              duplicate_tail=[(19, -50.0), (20, -30.0)])
    make_cell(sweep / "ppo_tc-net32c32-seed1", "ppo_tc", 1, returns=ten + [-80.0] * 10,
              errors={10: [0.1] * 4, 20: [0.1] * 4})
    for seed in (0, 1):
        make_cell(sweep / f"cppo-net32c32-seed{seed}", "cppo", seed, returns=[-70.0] * 20,
                  errors={10: [0.01] * 4, 20: [0.01] * 4})
    return sweep


def test_hand_checked_statistics(pool_dir):
    pool = load_pool(find_cells(pool_dir))
    ppo, cppo = preset_arms("stability")
    # final return = mean of the last 10% (2 of 20) episodes, after dedupe: seed 0 (-50 - 30) / 2 = -40, seed 1 -80
    fr = final_returns(pool, ppo)
    assert fr.to_dict() == {0: -40.0, 1: -80.0}
    t = stability_table(pool, [ppo, cppo]).set_index(["algo", "mark"])
    row = t.loc[("ppo_tc", 20)]
    assert row["frac_gt_0.4"] == pytest.approx(0.125)  # mean of 1/4 and 0/4 over the two seeds
    assert row["frac_gt_0.2"] == pytest.approx(0.25)  # mean of 2/4 and 0/4
    # Student-t over the seeds' 0.25 and 0: se = s / sqrt(2) = 0.125, t_{1, .975} = 12.706: 0.125 +- 1.588, clipped
    assert (row["frac_gt_0.4_lo"], row["frac_gt_0.4_hi"]) == (0.0, 1.0)
    assert row["frac_gt_0.4_per_seed"] == "0:0.25;1:0"
    assert row["n"] == 2 and row["failures_gt_0.4"] == 1 and row["oscillating"] == 1 and row["stuck"] == 0
    assert row["eval_return"] == pytest.approx((-10 * (1.5 + 1.1 + 1.3 + 1.05) / 4 - 11) / 2)
    assert t.loc[("cppo", 20), "frac_gt_0.2"] == 0
    by_claim = {c.claim: c for c in claims(pool)}
    zero = by_claim["C-PPO: no trajectory with error > 0.2 (or 0.4) at any mark"]
    assert zero.verdict == REPRODUCED and "0%" in zero.ours
    assert by_claim["ppo_tc 3x32: final training return"].verdict == NOT_RUN  # 20 episodes < the paper's 9000
    # -40 and -80: se = 20, t_{1, .975} = 12.706: -60 +- 254.1, clipped to <= 0 (a return cannot be positive)
    final = by_claim["ppo_tc 3x32: final training return"]
    assert final.ours == "-60 [-314, 0] (n=2)"
    assert (final.per_seed, final.episode) == ("0:-40;1:-80", 20)
    last = by_claim["PPO: fraction with error > 0.4 at the last mark"]
    assert (last.episode, last.per_seed, last.value) == (20, "0:0.25;1:0", 0.125)


def test_partial_and_corrupt_sweeps_are_listed_not_averaged(pool_dir, capsys):
    eval_csv = pool_dir / "cppo-net32c32-seed1" / names.EVAL_FILE
    eval_csv.write_text(eval_csv.read_text()[:-40])  # truncated after the cell finished
    rc = aggregate_main([str(pool_dir)])
    out = capsys.readouterr().out
    assert rc == 2
    assert f"corrupt     {pool_dir / 'cppo-net32c32-seed1'}: {eval_csv} does not match its recorded checksum" in out
    report = (pool_dir / "report" / "report.md").read_text()
    assert "cppo 3x32 seed 1 (corrupt)" in report
    assert "`stability`: 3 of 4 cells done" in report
    for exp in ("terminal_constraint", "stability", "generalization", "overfitting"):
        for ext in ("png", "pdf", "csv"):
            assert (pool_dir / "report" / f"{exp}.{ext}").stat().st_size > 0
    # the stability numbers use the one remaining C-PPO seed: n=1, never a silent n=2
    table = pd.read_csv(pool_dir / "report" / "stability.csv")
    assert set(table[table["algo"] == "cppo"]["n"]) == {1}


def test_claims_table_has_a_row_per_claim(pool_dir):
    assert aggregate_main([str(pool_dir)]) == 0  # all found cells are done; the missing ones are listed in the report
    claims_csv = pd.read_csv(pool_dir / "report" / "claims.csv", keep_default_na=False)
    report = (pool_dir / "report" / "report.md").read_text()
    section = report.split("## Claims")[1].split("\n## ")[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and ln.count("|") == 8][1:]  # minus header
    assert len(rows) == len(claims_csv) >= 20
    assert set(claims_csv["experiment"]) == {"terminal_constraint", "stability", "generalization", "overfitting",
                                             "audit"}
    assert {"value", "lo", "hi", "n", "per_seed", "episode"} <= set(claims_csv.columns)
    missing = claims_csv[claims_csv["experiment"] == "overfitting"]
    assert set(missing["verdict"]) == {NOT_RUN}  # the scale ends before the claims' episodes; ours shown all the same
    control = missing["claim"].str.startswith("PPO 3x32")  # the pool's ppo_tc 3x32 cells are the control arm
    assert set(missing[~control]["ours"]) == {"n/a"}
    ours = missing[control]["ours"].iloc[0]  # its curves (-100 -> -90) never learned: undecided, not "no collapse"
    assert ours.startswith("0 of 2 seeds") and ours.count("not learned") == 2
    assert not any(isinstance(v, float) and math.isnan(v) for v in claims_csv["verdict"])
    for needle in ("SPEC §", "design §", "../shared"):  # documents a user of the repository does not have
        cited = claims_csv.apply(lambda col, n=needle: col.astype(str).str.contains(n, regex=False))
        assert needle not in report and not cited.any().any()


def test_one_rule_for_a_cells_first_and_last_tenth_of_returns(tmp_path):
    """summary.json (peglab.evaluation.protocol.summarize), final_returns and results.csv average the same episodes,
    names.tenth's: of 25 episodes returning -1 .. -25, the first 2 (-1.5) and the last 2 ((-24 - 25) / 2)."""
    from types import SimpleNamespace

    from peglab.aggregate.results import results_table
    from peglab.evaluation.protocol import summarize

    assert [names.tenth(n) for n in (0, 1, 9, 10, 19, 20, 25, 99, 100)] == [1, 1, 1, 1, 1, 2, 2, 9, 10]
    sweep = tmp_path / "paper" / "tiny"
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=[-float(e) for e in range(1, 26)],
              errors={10: [0.1] * 4, 20: [0.1] * 4})
    summary = summarize(SimpleNamespace(scale=SimpleNamespace(name="tiny")), CellFiles(sweep / "ppo_tc-net32c32-seed0"))
    assert (summary[names.TRAIN_RETURN_FIRST], summary[names.TRAIN_RETURN_LAST]) == (-1.5, -24.5)
    cells = find_cells(sweep)
    assert list(final_returns(load_pool(cells), preset_arms("stability")[0])) == [-24.5]
    last = results_table(cells).set_index("metric").loc[names.TRAIN_RETURN_LAST]
    assert (last["value"], last["n"], last["mark"]) == (-24.5, 2, 25)


def test_results_table_by_hand(pool_dir):
    """results.csv: one row per (cell, mark, distribution, metric), numbers worked out from the fixture."""
    from peglab.aggregate.results import RESULT_COLUMNS, RESULTS_FILE, results_table

    table = results_table(find_cells(pool_dir))
    assert tuple(table.columns) == RESULT_COLUMNS
    seed0 = table[table["cell"] == str(pool_dir / "ppo_tc-net32c32-seed0")].set_index(["mark", "metric"])
    assert seed0.loc[(20, names.FRAC_ERR_GT_04), "value"] == 0.25  # 0.5 of [0.5, 0.1, 0.3, 0.05]
    assert seed0.loc[(20, names.FRAC_ERR_GT_02), "value"] == 0.5  # 0.5 and 0.3
    assert seed0.loc[(20, names.FRAC_ERR_GT_02), "n"] == 4
    assert seed0.loc[(20, "mean_final_error"), "value"] == pytest.approx(0.2375)
    assert seed0.loc[(20, names.EVAL_RETURN), "value"] == pytest.approx(-10 * (1 + 0.2375))
    # the last 10% of 20 episodes: episodes 19 and 20, whose resumed copies (-50, -30) win
    assert seed0.loc[(20, "train_return_last_10pct"), "value"] == -40.0
    assert seed0.loc[(20, "train_return_last_10pct"), "n"] == 2
    assert set(table["algo"]) == {"ppo_tc", "cppo"} and set(table["overrides"]) == {""}
    assert len(table) == 4 * (2 * 7 + 1)  # 4 cells x (2 marks x 7 eval metrics + the training return)

    assert aggregate_main([str(pool_dir)]) == 0
    loaded = pd.read_csv(pool_dir / RESULTS_FILE, keep_default_na=False, na_values=[""])
    assert len(loaded) == len(table) and list(loaded.columns) == list(RESULT_COLUMNS)
    claims_csv = pd.read_csv(pool_dir / "report" / "claims.csv")
    assert {"value", "lo", "hi", "n"} <= set(claims_csv.columns)
    cppo_return = claims_csv[claims_csv["claim"] == "cppo 3x32: final training return"].iloc[0]
    assert (cppo_return["value"], cppo_return["n"]) == (-70.0, 2)


def test_empty_tables_keep_their_header(tmp_path):
    """A folder with no done training cell still writes each figure's CSV with its columns."""
    make_cell(tmp_path / "paper" / "tiny" / "pi-net32c32-seed0", "pi", 0, returns=[], errors={0: [0.1]})
    assert aggregate_main([str(tmp_path / "paper" / "tiny")]) == 0
    report = tmp_path / "paper" / "tiny" / "report"
    for stem in ("terminal_constraint", "stability", "generalization", "overfitting"):
        frame = pd.read_csv(report / f"{stem}.csv")
        assert len(frame) == 0 and len(frame.columns) >= 3, stem


def test_the_audit_beside_the_rollouts_by_hand(tmp_path):
    """audit_vs_rollouts.csv pairs each cell's audit with its rollouts at the same mark and distribution; the
    agreement rule and the claim's share, worked out by hand."""
    from peglab.aggregate.criteria import NOT_REPRODUCED
    from peglab.aggregate.paper import audit_claims
    from peglab.aggregate.tables import AUDIT_CSV, audit_table

    sweep = tmp_path / "paper" / "tiny"
    ten = [-100.0] * 20
    # Agreement (tables.audit_agrees): the 95% Wilson intervals overlap, or the fractions lie within a factor 2.
    # seed 0, mark 10: predicted 10% + 0% of 1000 draws, [8.3%, 12.0%]; measured 0 of 100 above 0.2, [0, 3.7%]:
    # apart, and 0 is no factor of 10%: disagree. Mark 20: predicted 20% + 5% = 25%, [22.4%, 27.8%]; measured 50 of
    # 100 = 50%, [40.4%, 59.6%]: apart, but a factor 2: agree. seed 1, mark 20: predicted 0.1%, [0.02%, 0.56%];
    # measured 0 of 100, [0, 3.7%]: overlapping: agree (no factor exists at 0); mark 10 has no audit row: no point.
    # The audit's shifted row at mark 20 has no shifted rollouts: no point.
    hundred = lambda k, bad, good=0.1: [bad] * k + [good] * (100 - k)  # noqa: E731
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=ten,
              errors={10: hundred(0, 0.5), 20: [0.5] * 25 + [0.3] * 25 + [0.05] * 50},
              audit={(10, "train"): (0.1, 0.0), (20, "train"): (0.2, 0.05), (20, "shifted"): (0.5, 0.0)})
    make_cell(sweep / "ppo_tc-net32c32-seed1", "ppo_tc", 1, returns=ten, errors={10: hundred(0, 0.5),
                                                                                  20: hundred(0, 0.5)},
              audit={(20, "train"): (0.001, 0.0)})
    # the PI baseline on the shifted distribution: predicted 30%, [27.2%, 32.9%]; measured 75 of 100, [65.7%,
    # 82.5%]: apart, 2.5x: disagree
    make_cell(sweep / "generalization" / "pi-net32c32-seed0", "pi", 0, returns=[], errors={10: hundred(75, 0.5, 0)},
              dist="shifted", job="generalize", audit={(10, "shifted"): (0.3, 0.0)})
    # a second PI seed (the generalization preset makes one per seed) is a copy: PI ignores its seed; counted once
    make_cell(sweep / "generalization" / "pi-net32c32-seed1", "pi", 1, returns=[], errors={10: hundred(75, 0.5, 0)},
              dist="shifted", job="generalize", audit={(10, "shifted"): (0.3, 0.0)})
    pool = load_pool(find_cells(sweep))
    assert len(pool.pi_eval) == 100 and [r["trajectories"] for r in pi_rows(pool)] == [100]
    t = audit_table(pool).set_index(["source", "seed", "mark", "distribution"])
    assert len(t) == 4
    b = t.loc[("training", 0, 20, "train")]
    assert b["predicted"] == pytest.approx(0.25) and b["frac_gt_0.2"] == 0.5 and b["frac_gt_0.4"] == 0.25
    assert (b["predicted_lo"], b["predicted_hi"]) == (pytest.approx(0.2242, abs=1e-4), pytest.approx(0.2777, abs=1e-4))
    assert (b["frac_gt_0.2_lo"], b["frac_gt_0.2_hi"]) == (pytest.approx(0.4038, abs=1e-4),
                                                          pytest.approx(0.5962, abs=1e-4))
    assert b["audit_n"] == 1000 and b["agree"]  # apart, but within a factor 2
    assert not t.loc[("training", 0, 10, "train"), "agree"]  # apart, and no factor
    assert t.loc[("training", 1, 20, "train"), "agree"]  # overlapping intervals
    assert t.loc[("pi", 0, 10, "shifted"), "frac_gt_0.2"] == 0.75 and not t.loc[("pi", 0, 10, "shifted"), "agree"]
    trained, pi = audit_claims(pool)
    assert (trained.value, trained.n, trained.verdict) == (pytest.approx(2 / 3), 3, NOT_REPRODUCED)  # < 80%
    assert "2 of 3 points agree (66.7%;" in trained.ours and "seed 0 at 10 (train)" in trained.ours  # the largest gap
    assert (pi.value, pi.n, pi.verdict) == (0.0, 1, NOT_REPRODUCED)
    assert aggregate_main([str(sweep)]) == 0
    written = pd.read_csv(sweep / "report" / AUDIT_CSV)
    assert len(written) == 4 and (sweep / "report" / "audit.png").stat().st_size > 0
    assert {"predicted_lo", "predicted_hi"} <= set(written.columns)
    assert "## The stability audit against the rollouts" in (sweep / "report" / "report.md").read_text()


def test_seed_outcomes_by_hand(tmp_path):
    """outcomes.CRITERION on three seeds: one that reached the goal, one held at the box's lower edge, one failing
    away from an edge; the claims come again over the seed that reached the goal, labelled."""
    from peglab.aggregate.outcomes import EDGE, ELSEWHERE, REACHED
    from peglab.aggregate.paper import REACHED_ONLY, outcome_rows
    from peglab.aggregate.tables import outcomes_table

    sweep = tmp_path / "paper" / "tiny"
    # seed 0: 1 of 4 above 0.4 (25% <= 50%): reached. seed 1: 3 of 4 fail with |e_x| = 1.0 = x_d - 1 (x at the
    # lower edge of the default box [1, 3]): at an edge. seed 2: 3 of 4 fail with |e_x| = 0.5: x = 1.5, no edge.
    for seed, errs, ret in ((0, [0.5, 0.1, 0.1, 0.1], -50.0), (1, [10.0, 10.0, 10.0, 0.1], -4000.0),
                            (2, [5.0, 5.0, 5.0, 0.1], -3000.0)):
        make_cell(sweep / f"ppo_tc-net32c32-seed{seed}", "ppo_tc", seed, returns=[ret] * 20,
                  errors={10: [0.1] * 4, 20: errs})
    pool = load_pool(find_cells(sweep))
    table = outcomes_table(pool).set_index("seed")
    assert table["outcome"].to_dict() == {0: REACHED, 1: EDGE, 2: ELSEWHERE}
    assert table.loc[1, "at_edge"] == 1.0 and table.loc[2, "at_edge"] == 0.0 and table.loc[0, "mark"] == 20
    assert table["frac_gt_0.4"].to_dict() == {0: 0.25, 1: 0.75, 2: 0.75}
    (row,) = outcome_rows(pool)
    assert (row["seeds"], row[REACHED], row[EDGE], row[ELSEWHERE]) == (3, "1 (seed 0)", "1 (seed 1)", "1 (seed 2)")
    by_claim = {c.claim: c for c in claims(pool)}
    every = by_claim["ppo_tc 3x32: final training return"]
    reached = by_claim[f"{REACHED_ONLY} ppo_tc 3x32: final training return"]
    assert every.per_seed == "0:-50;1:-4000;2:-3000" and every.n == 3
    assert reached.per_seed == "0:-50" and reached.n == 1 and reached.value == -50.0


def test_partial_reads_unfinished_cells_up_to_their_last_row(tmp_path, capsys):
    """--partial: a running cell's rows up to its last complete line are in the numbers and the report names it;
    without --partial it is listed and left out."""
    from peglab.aggregate.claims import NOT_RUN, NOT_YET
    from peglab.aggregate.claims import verdict as _verdict

    sweep = tmp_path / "paper" / "tiny"
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=[-90.0] * 20, errors={10: [0.1] * 4,
                                                                                        20: [0.1] * 4})
    live = sweep / "ppo_tc-net32c32-seed1"
    make_cell(live, "ppo_tc", 1, returns=[-100.0] * 12, errors={10: [0.5, 0.1, 0.1, 0.1]}, done=False)
    with open(live / names.CURVE_FILE, "a") as f:
        f.write("13,1300,13,train_return,-5")  # a row being written when the report was made: left out
    assert aggregate_main([str(sweep)]) == 1  # an unfinished cell
    t = pd.read_csv(sweep / "report" / "stability.csv")
    assert set(t["n"]) == {1}  # seed 1 not in the numbers
    capsys.readouterr()
    assert aggregate_main([str(sweep), "--partial"]) == 1
    pool = load_pool(find_cells(sweep), partial=True)
    assert pool.partial == {str(live): 12} and pool.reached == 12 and pool.episodes == 12
    assert len(pool.curve[pool.curve["seed"] == 1]) == 12
    t = pd.read_csv(sweep / "report" / "stability.csv").set_index("mark")
    assert t.loc[10, "n"] == 2 and t.loc[10, "frac_gt_0.4_per_seed"] == "0:0;1:0.25" and t.loc[20, "n"] == 1
    report = (sweep / "report" / "report.md").read_text()
    assert "**Partial**" in report and "| ppo_tc-net32c32-seed1 | 12 | 10 |" in report
    assert "read unfinished (--partial): ppo_tc 3x32 seed 1 (running)" in report
    assert _verdict("reproduced", 9000, 5000, 5, 9000) == NOT_YET  # the scale gets there; the cells have not
    assert _verdict("reproduced", 9000, 2000, 5, 2000) == NOT_RUN


def test_every_preset_has_its_experiment_module():
    """presets.PRESETS (what `make reproduce-paper` runs) and the aggregator's registry name the same experiments,
    and each has its YAML: a preset without its figure and claims would be reported as nothing."""
    from peglab import conf_dir
    from peglab.aggregate.experiments import EXPERIMENTS
    from peglab.schema.presets import PRESETS

    assert set(EXPERIMENTS) == set(PRESETS)
    for name, module in EXPERIMENTS.items():
        assert (conf_dir() / "experiment" / f"{name}.yaml").exists()
        assert callable(module.figures) and callable(module.claims)


def test_a_preset_the_scale_leaves_out_is_said_not_run_not_missing(tmp_path):
    """A scale without the overfitting preset (quick): its shared 3x32 cells are done, the others never trained:
    the Cells list says so, it does not list them as missing."""
    global SCALE
    saved = SCALE
    SCALE = {**saved, "presets": ["terminal_constraint", "stability", "generalization"]}
    try:
        sweep = tmp_path / "paper" / "tiny"
        for algo in ("ppo_tc", "cppo"):
            for seed in (0, 1):
                make_cell(sweep / f"{algo}-net32c32-seed{seed}", algo, seed, returns=[-70.0] * 20,
                          errors={10: [0.01] * 4, 20: [0.01] * 4})
    finally:
        SCALE = saved
    assert aggregate_main([str(sweep)]) == 0
    cells = (sweep / "report" / "report.md").read_text().split("## Cells")[1]
    line = next(ln for ln in cells.splitlines() if ln.startswith("- `overfitting`"))
    assert "preset not run at this scale (`scale.presets`): 4 of its 24 cells are done" in line
    assert "(missing)" not in line


def test_failure_kinds_are_counted_per_seed_not_pooled(tmp_path, monkeypatch):
    """One seed stuck everywhere must not hide the other seed's mix: at the last mark (20) seed 0 fails 3 of 4
    (2 oscillating, 1 drifting), seed 1 fails 4 of 4, all stuck; pooled that would read 'mostly stuck'."""
    import peglab.aggregate.plots as plots
    from peglab.aggregate.tables import seed_failure_kinds

    sweep = tmp_path / "paper" / "tiny"
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=[-100.0] * 20,
              errors={10: [0.5] * 4, 20: [0.5, 0.6, 0.7, 0.1]},
              classes={(20, 0): "oscillating", (20, 1): "oscillating", (20, 2): "drifting"})
    make_cell(sweep / "ppo_tc-net32c32-seed1", "ppo_tc", 1, returns=[-100.0] * 20,
              errors={10: [0.1] * 4, 20: [0.9] * 4})
    pool = load_pool(find_cells(sweep))
    ppo, cppo = preset_arms("stability")
    kinds = seed_failure_kinds(pool, [ppo, cppo]).set_index("seed")
    assert kinds.loc[0, ["mark", "failures", "trajectories", "oscillating", "drifting", "stuck"]].tolist() == \
        [20, 3, 4, 2, 1, 0]
    assert kinds.loc[1, ["failures", "oscillating", "drifting", "stuck"]].tolist() == [4, 0, 0, 4]
    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, out, stem: figures.append((stem, fig)) or [])
    plots.stability_figure(pool, tmp_path, [ppo, cppo])
    fig = dict(figures)["stability"]
    panel = fig.axes[2]
    assert [t.get_text().split("\n")[-1] for t in panel.get_xticklabels()] == ["seed 0", "seed 1"]
    heights = {}  # each kind's bar per seed, as a share of that seed's failures
    for container, cls in zip(panel.containers, names.FAILURE_CLASSES, strict=True):
        heights[cls] = [round(b.get_height(), 6) for b in container]
    assert heights == {"oscillating": [pytest.approx(200 / 3), 0], "drifting": [pytest.approx(100 / 3), 0],
                       "stuck": [0, 100]}
    assert [t.get_text() for t in panel.texts] == ["3/4", "4/4"]


def test_the_audit_criterion_counts_both_sides_uncertainty():
    """Synthetic points whose answer is known: a few trajectories agree with almost any prediction (their interval
    is wide), many trajectories and draws only with a close one; a factor 2 agrees whatever the intervals."""
    from peglab.aggregate.stats import wilson
    from peglab.aggregate.tables import audit_agrees

    assert audit_agrees(wilson(2, 1000), wilson(0, 64))  # 0.2% predicted, 0 of 64 seen: [0, 5.7%] holds it
    assert not audit_agrees(wilson(100, 1000), wilson(0, 1000))  # 10% against 0 of 1000: apart, no factor
    assert audit_agrees(wilson(100, 1000), wilson(1, 8))  # 10% against 1 of 8: [2.2%, 47%] holds it
    assert not audit_agrees(wilson(100, 20000), wilson(150, 1000))  # 0.5% against 15%: apart, 30x
    assert audit_agrees(wilson(2000, 20000), wilson(190, 1000))  # 10% against 19%: apart, but a factor 1.9
    assert not audit_agrees(wilson(2000, 20000), wilson(250, 1000))  # 10% against 25%: apart, 2.5x
    assert audit_agrees(wilson(0, 20000), wilson(0, 8000))  # both zero: the intervals meet at 0
    assert not audit_agrees(wilson(0, 0), wilson(0, 10))  # no draws: nothing to agree with


def test_the_audit_predicts_each_trajectory_confusion_matrix_by_hand(tmp_path):
    """One cell of 100 test trajectories at mark 20 whose rows carry the audit's prediction, one older cell whose
    rows and audit do not. Measured: 30 at 0.5 (the first 10 oscillating, the rest stuck; the last 5 of them end on
    the box's lower z edge), 20 at 0.3, 50 at 0.05. Predicted: 0.6 for the first 25, 0.1 for the 5 at the edge,
    0.25 for the 20, 0.45 for 5 of the 50, 0 for the rest. Above 0.2: TP 45, FP 5, FN 5 (the edge ones), TN 45;
    above 0.4: TP 25, FP 5, FN 5, TN 65; every failure away from the edge was predicted (recall_local 1)."""
    from peglab.aggregate.confusion import CONFUSION_CSV, confusion_table
    from peglab.aggregate.tables import EQUILIBRIUM_RULE, GOAL_RULE, audit_table

    sweep = tmp_path / "paper" / "tiny"
    errors = [0.5] * 30 + [0.3] * 20 + [0.05] * 50
    predicted = [0.6] * 25 + [0.1] * 5 + [0.25] * 20 + [0.45] * 5 + [0.0] * 45
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=[-100.0] * 20, errors={20: errors},
              predicted={20: predicted}, classes={(20, i): "oscillating" for i in range(10)},
              final_z={(20, i): -3.0 for i in range(25, 30)}, audit={(20, "train"): (0.0, 1.0)},
              audit_extra={(20, "train", "pred_gt_0.2"): 0.48, (20, "train", "pred_gt_0.4"): 0.31})
    make_cell(sweep / "ppo_tc-net32c32-seed1", "ppo_tc", 1, returns=[-100.0] * 20, errors={20: errors},
              audit={(20, "train"): (0.0, 1.0)})
    pool = load_pool(find_cells(sweep))
    c = confusion_table(pool).set_index(["seed", "threshold"])
    assert list(c.index) == [(0, 0.2), (0, 0.4)]  # the older cell's rows have no prediction: no point
    at2, at4 = c.loc[(0, 0.2)], c.loc[(0, 0.4)]
    assert (at2["tp"], at2["fp"], at2["fn"], at2["tn"]) == (45, 5, 5, 45)
    assert (at2["precision"], at2["recall"], at2["recall_local"]) == (0.9, 0.9, 1.0)
    assert (at2["box_edge_failures"], at2["box_edge_predicted"]) == (5, 0)
    assert (at4["tp"], at4["fp"], at4["fn"], at4["tn"]) == (25, 5, 5, 65) and at4["fp_oscillating"] == 0
    assert at4["precision"] == pytest.approx(25 / 30) and at4["recall_local"] == 1.0
    assert (at4["oscillating_failures"], at4["oscillating_predicted"], at4["stuck_failures"],
            at4["stuck_predicted"]) == (10, 10, 15, 15)
    t = audit_table(pool).set_index("seed")
    assert t.loc[0, "rule"] == EQUILIBRIUM_RULE and t.loc[1, "rule"] == GOAL_RULE
    # 48% of 1000 draws against 50 of 100, 31% against 30 of 100: the intervals overlap at both thresholds
    assert t.loc[0, "predicted"] == 0.48 and t.loc[0, "predicted_gt_0.4"] == 0.31
    assert t.loc[0, "agree_0.2"] and t.loc[0, "agree_0.4"] and t.loc[0, "agree"]
    # the older audit: eq_unstable + eq_missing = 100% against 50%: a factor 2 exactly, agree at 0.2 (only)
    assert t.loc[1, "predicted"] == 1.0 and t.loc[1, "agree"] and t.loc[1, "agree_0.4"] != t.loc[1, "agree_0.4"]
    assert aggregate_main([str(sweep)]) == 0
    written = pd.read_csv(sweep / "report" / CONFUSION_CSV)
    assert len(written) == 2 and set(written["seed"]) == {0}
    report = (sweep / "report" / "report.md").read_text()
    assert "### Trajectory by trajectory" in report and "| 45 | 5 | 5 | 45 | 0 | 90% | 90% | 100% |" in report
