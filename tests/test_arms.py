"""The arms report of a sweep that is not (only) the paper's presets (peglab.aggregate.arms, .sweep_kind), on
synthetic cells whose numbers are checked by hand (no training)."""

from __future__ import annotations

import filecmp

import pandas as pd
import pytest
import yaml

from peglab import names
from peglab.aggregate.__main__ import main as aggregate_main
from peglab.aggregate.arms import ARMS_CSV, ARMS_MD, ARMS_SEEDS_CSV
from peglab.aggregate.cells import find_cells
from peglab.aggregate.data import load_pool
from peglab.aggregate.paper import write_paper
from peglab.aggregate.sweep_kind import split_sweep
from peglab.cells.store import CellFiles
from tests.test_aggregate import make_cell

DEFAULT_LR, HIGH_LR = 0.0001, 0.0003  # conf/algo/ppo_tc.yaml's lr, and the swept value


def lr_cell(root, algo, seed, lr, identity, **kw):
    """`test_aggregate.make_cell`, then the config and identity a `-m algo.lr=...` sweep gives: the config holds
    the lr the cell ran (its group's default where the cell does not override it), provenance.json its identity."""
    make_cell(root, algo, seed, **kw)
    files = CellFiles(root)
    config = files.read_config()
    config["algo"]["lr"] = lr
    files.config.write_text(yaml.safe_dump(config, sort_keys=False))  # not checksummed: the tables are
    files.write_provenance(identity=identity)


def record(sweep, experiment, overrides):
    (sweep / names.SWEEPS_DIR).mkdir(parents=True, exist_ok=True)
    (sweep / names.SWEEPS_DIR / f"{experiment}-0123abcd.yaml").write_text(yaml.safe_dump({"overrides": overrides}))


SHARED = {"scale.episodes": 20}  # every cell overrides it: shown once, in no arm's label
TEN = [-100.0] * 10


@pytest.fixture
def lr_sweep(tmp_path):
    """`peglab -m algo.lr=1e-4,3e-4 seed=0,1,2`: two arms of ppo_tc 3x32, the default lr's and 3e-4's; the third
    seed of 3e-4 still running."""
    sweep = tmp_path / "default" / "tiny"
    record(sweep, "sweep", ["algo.lr=1e-4,3e-4", "seed=0,1,2"])
    low, high = dict(SHARED), {**SHARED, "algo.lr": HIGH_LR}
    # default lr: final returns (last 10% = 2 of 20 episodes) -50 and -80; at mark 20 seed 0 has 1 of 4 above 0.4
    # and 2 of 4 above 0.2, seed 1 none; the audit at mark 20: (eq_unstable, eq_missing) (0.2, 0.05) and (0, 0.1)
    # (mark 10's must not count)
    lr_cell(sweep / "ppo_tc-net32c32-seed0-a", "ppo_tc", 0, DEFAULT_LR, low, returns=TEN + [-100.0] * 8 + [-40, -60],
            errors={10: [0.1] * 4, 20: [0.5, 0.1, 0.3, 0.05]},
            audit={(10, "train"): (0.9, 0.9), (20, "train"): (0.2, 0.05)})
    lr_cell(sweep / "ppo_tc-net32c32-seed1-a", "ppo_tc", 1, DEFAULT_LR, low, returns=TEN + [-80.0] * 10,
            errors={10: [0.1] * 4, 20: [0.1] * 4}, audit={(20, "train"): (0.0, 0.1)})
    # lr 3e-4: final returns -30 and -20; at mark 20 seed 0 settles everywhere, seed 1 fails everywhere
    lr_cell(sweep / "ppo_tc-net32c32-seed0-b", "ppo_tc", 0, HIGH_LR, high, returns=TEN + [-30.0] * 10,
            errors={10: [0.5] * 4, 20: [0.01] * 4})
    lr_cell(sweep / "ppo_tc-net32c32-seed1-b", "ppo_tc", 1, HIGH_LR, high, returns=TEN + [-20.0] * 10,
            errors={10: [0.01] * 4, 20: [0.5] * 4})
    lr_cell(sweep / "ppo_tc-net32c32-seed2-b", "ppo_tc", 2, HIGH_LR, high, returns=TEN, errors={10: [0.9] * 4},
            done=False)
    return sweep


LOW_ARM, HIGH_ARM = "ppo_tc 3x32 algo.lr=0.0001 (default)", "ppo_tc 3x32 algo.lr=0.0003"


def test_two_arms_by_hand(lr_sweep):
    assert aggregate_main([str(lr_sweep)]) == 1  # a cell is still running
    report = lr_sweep / "report"
    arms = pd.read_csv(report / ARMS_CSV, keep_default_na=False, na_values=[""]).set_index("arm")
    assert list(arms.index) == [LOW_ARM, HIGH_ARM]  # the default's value named, the shared override in neither
    low, high = arms.loc[LOW_ARM], arms.loc[HIGH_ARM]
    assert pd.isna(low["overrides"]) and high["overrides"] == "algo.lr=0.0003"  # '' (none) reads as NaN
    assert (low["seeds"], low["cells_done"], high["seeds"], high["cells_done"]) == (2, 2, 3, 2)
    assert (low["mark"], high["mark"], high["seeds_at_mark"]) == (20, 20, 2)  # the running seed is not read
    # training return: median of -50 and -80, their range
    assert (low["train_return_last_10pct_median"], low["train_return_last_10pct_min"],
            low["train_return_last_10pct_max"]) == (-65.0, -80.0, -50.0)
    assert (high["train_return_last_10pct_median"], high["train_return_last_10pct_min"],
            high["train_return_last_10pct_max"]) == (-25.0, -30.0, -20.0)
    gt04, gt02 = f"{names.FRAC_ERR_GT_04}/train", f"{names.FRAC_ERR_GT_02}/train"
    assert (low[f"{gt04}_median"], low[f"{gt04}_min"], low[f"{gt04}_max"]) == (0.125, 0.0, 0.25)
    assert (low[f"{gt02}_median"], low[f"{gt02}_min"], low[f"{gt02}_max"]) == (0.25, 0.0, 0.5)
    assert (high[f"{gt04}_median"], high[f"{gt04}_min"], high[f"{gt04}_max"]) == (0.5, 0.0, 1.0)
    # the deterministic return over the first train_horizon steps: -10 (1 + error) per trajectory, mean error
    # 0.2375 for seed 0 and 0.1 for seed 1
    ret = f"{names.EVAL_RETURN}/train"
    assert low[f"{ret}_min"] == pytest.approx(-12.375) and low[f"{ret}_max"] == pytest.approx(-11.0)
    assert low[f"{ret}_median"] == pytest.approx((-12.375 - 11.0) / 2)
    # the audit at mark 20 only (mark 10's 0.9 is not the last mark)
    assert (low["audit/eq_missing/train_median"], low["audit/eq_missing/train_min"],
            low["audit/eq_missing/train_max"]) == pytest.approx((0.075, 0.05, 0.1))
    assert low["audit/eq_unstable/train_median"] == pytest.approx(0.1)
    assert pd.isna(high["audit/eq_unstable/train_median"])  # no audit rows: no number, not 0

    seeds = pd.read_csv(report / ARMS_SEEDS_CSV, keep_default_na=False, na_values=[""])
    assert len(seeds) == 5 and list(seeds["status"]).count(names.RUNNING) == 1
    s = seeds.set_index(["arm", "seed"])
    assert s.loc[(LOW_ARM, 0), "train_return_last_10pct"] == -50.0
    assert (s.loc[(LOW_ARM, 0), gt04], s.loc[(LOW_ARM, 0), gt02]) == (0.25, 0.5)
    assert s.loc[(HIGH_ARM, 1), gt04] == 1.0 and pd.isna(s.loc[(HIGH_ARM, 2), gt04])

    md = (report / ARMS_MD).read_text()
    assert f"| {LOW_ARM} | 2 | 2 | -65 [-80, -50] |" in md
    assert f"| {LOW_ARM} | train | 20 | 2 | -11.69 [-12.38, -11] | 12.5% [0%, 25%] | 25% [0%, 50%] |" in md
    assert "`scale.episodes=20`" in md and "Swept: `algo.lr`" in md
    assert (report / "arms.png").stat().st_size > 0 and (report / "arms.pdf").stat().st_size > 0


def test_a_plain_sweep_gets_no_paper_claims(lr_sweep):
    """The 52-claims report is gone: report.md points to arms.md and lists no claim."""
    aggregate_main([str(lr_sweep)])
    report = lr_sweep / "report"
    text = (report / "report.md").read_text()
    assert "[arms.md](arms.md)" in text and "not a preset sweep" in text and "`sweeps/sweep-*.yaml`" in text
    assert "not run at this scale" not in text and "## Claims" not in text
    assert not (report / "claims.csv").exists() and not (report / "stability.png").exists()


def test_the_rule_that_tells_a_preset_sweep(tmp_path, lr_sweep):
    cells = find_cells(lr_sweep)
    assert not split_sweep(lr_sweep, cells).preset
    record(lr_sweep, "stability", ["scale=tiny"])  # a preset ran here too: the lr arm is an extra one
    split = split_sweep(lr_sweep, cells)
    assert split.preset and split.arms and "stability" in split.why
    assert {c.root.name for c in split.extra} == {"ppo_tc-net32c32-seed0-b", "ppo_tc-net32c32-seed1-b",
                                                  "ppo_tc-net32c32-seed2-b"}
    record(lr_sweep, "stability", ["algo.lr=1e-4,3e-4"])  # the preset's own sweep over lr: both are preset cells
    split = split_sweep(lr_sweep, cells)
    assert split.preset and not split.arms and len(split.paper) == len(cells)
    no_record = tmp_path / "elsewhere" / "tiny"
    assert not split_sweep(no_record, []).preset and split_sweep(tmp_path / "paper" / "tiny", []).preset


@pytest.fixture
def preset_dir(tmp_path):
    """The stability preset's cells and the PI baseline in paper/tiny (no sweep record: copied, or run one by one)."""
    sweep = tmp_path / "paper" / "tiny"
    make_cell(sweep / "ppo_tc-net32c32-seed0", "ppo_tc", 0, returns=TEN + [-90.0] * 10,
              errors={10: [0.1] * 4, 20: [0.5, 0.1, 0.3, 0.05]}, audit={(20, "train"): (0.2, 0.05)})
    make_cell(sweep / "ppo_tc-net32c32-seed1", "ppo_tc", 1, returns=TEN + [-80.0] * 10,
              errors={10: [0.1] * 4, 20: [0.1] * 4})
    for seed in (0, 1):
        make_cell(sweep / f"cppo-net32c32-seed{seed}", "cppo", seed, returns=[-70.0] * 20,
                  errors={10: [0.01] * 4, 20: [0.01] * 4})
    make_cell(sweep / "pi-net32c32-seed0", "pi", 0, returns=[], errors={0: [0.1]})
    return sweep


def test_a_preset_sweep_writes_the_paper_report_as_before(preset_dir, tmp_path):
    """The paper's report of a preset-only folder: every file what write_paper writes from all its cells (the
    aggregator before arms existed), and no arms report."""
    assert aggregate_main([str(preset_dir)]) == 0
    report = preset_dir / "report"
    assert not any((report / f).exists() for f in (ARMS_MD, ARMS_CSV, ARMS_SEEDS_CSV, "arms.png"))
    alone = tmp_path / "alone"
    alone.mkdir()
    write_paper(load_pool(find_cells(preset_dir)), alone)
    files = sorted(p.name for p in alone.iterdir() if p.suffix in (".csv", ".md"))
    assert len(files) >= 7 and sorted(p.name for p in report.iterdir() if p.suffix in (".csv", ".md")) == files
    _, differ, missing = filecmp.cmpfiles(report, alone, [f for f in files if f != "report.md"], shallow=False)
    assert differ == [] and missing == []
    ours, theirs = (report / "report.md").read_text(), (alone / "report.md").read_text()
    assert ours == theirs.replace(str(alone), str(report))  # the title names the folder; nothing else differs


def test_a_mixed_folder_gets_both(preset_dir):
    """Preset cells plus a plain sweep's extra arm: the paper's claims over the preset cells only, linked to
    arms.md, which compares every trained arm."""
    record(preset_dir, "stability", ["scale=tiny"])
    record(preset_dir, "sweep", ["name=paper", "algo.lr=3e-4", "seed=0,1"])
    for seed, ret in ((0, -30.0), (1, -20.0)):
        lr_cell(preset_dir / f"ppo_tc-net32c32-seed{seed}-algo.lr=0.0003", "ppo_tc", seed, HIGH_LR,
                {"algo.lr": HIGH_LR}, returns=TEN + [ret] * 10, errors={20: [0.01] * 4})
    for c in find_cells(preset_dir):  # every other cell ran the default lr
        if "algo.lr" not in c.root.name and c.config["algo"]["name"] != "pi":
            c.config["algo"]["lr"] = DEFAULT_LR
            (c.root / names.CONFIG_FILE).write_text(yaml.safe_dump(c.config, sort_keys=False))
    assert aggregate_main([str(preset_dir)]) == 0
    report = preset_dir / "report"
    claims = pd.read_csv(report / "claims.csv", keep_default_na=False)
    assert not claims["claim"].str.contains("algo.lr").any()  # no claims for the extra arm
    ppo = claims[claims["claim"] == "ppo_tc 3x32: final training return"].iloc[0]
    assert ppo["per_seed"] == "0:-90;1:-80"  # the preset cells' seeds only
    text = (report / "report.md").read_text()
    assert "## Claims" in text and "[arms.md](arms.md)" in text.split("## Claims")[0]
    arms = pd.read_csv(report / ARMS_CSV, keep_default_na=False).set_index("arm")
    assert list(arms.index) == ["cppo 3x32 algo.lr=0.0001 (default)", LOW_ARM, HIGH_ARM]
    assert arms.loc[HIGH_ARM, "train_return_last_10pct_median"] == -25.0
    assert arms.loc[LOW_ARM, "train_return_last_10pct_median"] == -85.0


def test_partial_reads_the_running_seed(lr_sweep):
    """--partial: the running seed's training return (its 10 episodes so far: the last one, -100) joins the
    median; it has no evaluation at the arm's last mark, so the fractions stay over the two done seeds."""
    aggregate_main([str(lr_sweep), "--partial"])
    report = lr_sweep / "report"
    high = pd.read_csv(report / ARMS_CSV).set_index("arm").loc[HIGH_ARM]
    assert (high["train_return_last_10pct_median"], high["train_return_last_10pct_min"]) == (-30.0, -100.0)
    assert high["seeds_at_mark"] == 2 and high[f"{names.FRAC_ERR_GT_04}/train_median"] == 0.5
    assert "**Partial**" in (report / ARMS_MD).read_text()


def episodes_cell(root, seed, episodes, returns, errors):
    """A cell of `peglab -m scale.episodes=10,20 scale.eval_marks=[10] ...`: its config holds the budget it ran,
    provenance.json the override (scale.episodes is an identity key)."""
    make_cell(root, "ppo_tc", seed, returns=returns, errors=errors)
    files = CellFiles(root)
    config = files.read_config()
    config["scale"] |= {"episodes": episodes, "eval_marks": sorted(errors), "checkpoint_marks": sorted(errors)}
    files.config.write_text(yaml.safe_dump(config, sort_keys=False))
    files.write_provenance(identity={"scale.episodes": episodes})


def test_a_sweep_over_the_budget_compares_its_arms(tmp_path):
    """`-m scale.episodes=10,20`: the cells differ in their scale section; the arms report takes them, each arm
    at its own last mark and its curve binned over its own episodes; the paper's report refuses such a folder,
    naming the keys."""
    from peglab.aggregate.arms import arm_scale, find_arms
    from peglab.aggregate.tables import seed_curves

    sweep = tmp_path / "default" / "tiny"
    record(sweep, "sweep", ["scale.episodes=10,20", "seed=0,1"])
    for seed, (short, long) in enumerate(((-60.0, -30.0), (-70.0, -20.0))):
        episodes_cell(sweep / f"ppo_tc-net32c32-seed{seed}-scale.episodes=10", seed, 10, [-100.0] * 9 + [short],
                      {10: [0.5] * 4})
        episodes_cell(sweep / f"ppo_tc-net32c32-seed{seed}-scale.episodes=20", seed, 20,
                      TEN + [-100.0] * 8 + [long] * 2, {10: [0.5] * 4, 20: [0.01, 0.01, 0.01, 0.3]})
    assert aggregate_main([str(sweep)]) == 0
    report = sweep / "report"
    arms = pd.read_csv(report / ARMS_CSV).set_index("arm")
    short_arm, long_arm = "ppo_tc 3x32 scale.episodes=10", "ppo_tc 3x32 scale.episodes=20"
    assert list(arms.index) == [short_arm, long_arm]
    assert (arms.loc[short_arm, "mark"], arms.loc[long_arm, "mark"]) == (10, 20)  # each arm's own last mark
    # the last 10% of each cell's episodes: 1 of 10 (-60, -70), 2 of 20 (-30, -20)
    assert arms.loc[short_arm, "train_return_last_10pct_median"] == -65.0
    assert arms.loc[long_arm, "train_return_last_10pct_median"] == -25.0
    gt04, gt02 = f"{names.FRAC_ERR_GT_04}/train", f"{names.FRAC_ERR_GT_02}/train"
    assert arms.loc[short_arm, f"{gt04}_median"] == 1.0 and arms.loc[long_arm, f"{gt04}_median"] == 0.0
    assert arms.loc[long_arm, f"{gt02}_median"] == 0.25
    md = (report / ARMS_MD).read_text()
    assert ("The cells differ in `scale.checkpoint_marks`, `scale.episodes`, `scale.eval_marks`: each arm ran its "
            "own cells'") in md and "4 test trajectories" in md and "training episodes per cell" not in md
    seeds = pd.read_csv(report / ARMS_SEEDS_CSV).set_index(["arm", "seed"])
    assert (seeds.loc[(short_arm, 0), "episodes"], seeds.loc[(long_arm, 1), "episodes"]) == (10, 20)

    pool = load_pool(find_cells(sweep), mixed_scale=True)
    found, _, _ = find_arms(pool)
    for a, episodes in zip(found, (10, 20), strict=True):
        curve = seed_curves(arm_scale(pool, a), a.arm)  # binned over the arm's own budget
        assert curve["episode"].max() == episodes and set(curve["seed"]) == {0, 1}
    assert seed_curves(pool, found[0].arm).empty  # the pool's scale has no episodes of its own

    with pytest.raises(ValueError, match=r"the folder's cells differ in scale\.checkpoint_marks, scale\.episodes, "
                                         r"scale\.eval_marks; the paper's claims need one"):
        load_pool(find_cells(sweep))


def test_a_preset_swept_over_a_key_labels_every_arm_its_value(preset_dir):
    """`experiment=stability -m algo.lr=1e-4,3e-4`: the paper's claims once per value, the default's arm named by
    its value too (it was the unprefixed one), and no arms report (every cell is a preset cell)."""
    low, high = "[algo.lr=0.0001 (default)]", "[algo.lr=0.0003]"
    record(preset_dir, "stability", ["algo.lr=1e-4,3e-4"])
    for algo, (a, b) in (("ppo_tc", (-30.0, -20.0)), ("cppo", (-60.0, -50.0))):
        for seed, ret in ((0, a), (1, b)):
            lr_cell(preset_dir / f"{algo}-net32c32-seed{seed}-algo.lr=0.0003", algo, seed, HIGH_LR,
                    {"algo.lr": HIGH_LR}, returns=TEN + [ret] * 10, errors={10: [0.01] * 4, 20: [0.01] * 4})
    for c in find_cells(preset_dir):
        if "algo.lr" not in c.root.name and c.config["algo"]["name"] != "pi":
            c.config["algo"]["lr"] = DEFAULT_LR
            (c.root / names.CONFIG_FILE).write_text(yaml.safe_dump(c.config, sort_keys=False))
    assert aggregate_main([str(preset_dir)]) == 0
    report = preset_dir / "report"
    assert not (report / ARMS_MD).exists()
    claims = pd.read_csv(report / "claims.csv", keep_default_na=False)
    assert all(low in c or high in c for c in claims["claim"])  # none unlabelled
    claims = claims[claims["experiment"] == "stability"].set_index("claim")
    assert claims.loc[f"ppo_tc 3x32 {low}: final training return", "per_seed"] == "0:-90;1:-80"
    assert claims.loc[f"ppo_tc 3x32 {high}: final training return", "per_seed"] == "0:-30;1:-20"
    assert claims.loc[f"cppo 3x32 {high}: final training return", "per_seed"] == "0:-60;1:-50"
    assert f"{low} C-PPO: no trajectory with error > 0.2 (or 0.4) at any mark" in claims.index
    arms = set(pd.read_csv(report / "stability.csv")["arm"])
    assert {"ppo_tc 3x32 [algo.lr=0.0001 (default)]", "ppo_tc 3x32 [algo.lr=0.0003]"} <= arms


def test_a_preset_run_at_two_budgets_gets_its_arms_compared_not_claims(tmp_path, capsys):
    """`experiment=stability -m scale.episodes=10,20`: preset cells that differ in their scale. The paper's claims
    need one scale (the error names the keys, exit 2); the arms report compares them instead, and report.md says
    why there is no paper report."""
    sweep = tmp_path / "paper" / "tiny"
    record(sweep, "stability", ["scale.episodes=10,20"])
    for seed in (0, 1):
        episodes_cell(sweep / f"ppo_tc-net32c32-seed{seed}-scale.episodes=10", seed, 10, [-100.0] * 9 + [-60.0],
                      {10: [0.5] * 4})
        episodes_cell(sweep / f"ppo_tc-net32c32-seed{seed}-scale.episodes=20", seed, 20, TEN + [-30.0] * 10,
                      {10: [0.5] * 4, 20: [0.01] * 4})
    assert aggregate_main([str(sweep)]) == 2
    assert "the folder's cells differ in scale.checkpoint_marks, scale.episodes" in capsys.readouterr().err
    report = sweep / "report"
    arms = pd.read_csv(report / ARMS_CSV).set_index("arm")
    assert list(arms.index) == ["ppo_tc 3x32 scale.episodes=10", "ppo_tc 3x32 scale.episodes=20"]
    assert list(arms["mark"]) == [10, 20] and list(arms["train_return_last_10pct_median"]) == [-60.0, -30.0]
    for text in ((report / ARMS_MD).read_text(), (report / "report.md").read_text()):
        assert "is a preset sweep (its sweep records name the preset stability), but the paper's report could not " \
               "be made of it (the folder's cells differ in scale.checkpoint_marks" in text
    assert not (report / "claims.csv").exists()


def test_many_arms_with_long_labels_are_numbered_and_keep_their_colours(tmp_path, monkeypatch):
    """Nine arms whose labels run past 100 characters: the axes carry the arms' numbers, the key beneath the
    figure each full label (wrapped), and each arm's colour is its label's (`plots.arm_colours`), not its place."""
    import peglab.aggregate.arms as arms_mod
    from peglab.aggregate.plots import arm_colours

    sweep = tmp_path / "default" / "tiny"
    record(sweep, "sweep", ["algo.lr=1e-5,...", "algo.ent_coef=0,0.01,0.1"])
    long = "algo.clip_epsilon=0.2 algo.gae_lambda=0.95 algo.gamma=0.99 algo.max_grad_norm=0.5"
    for i, (lr, ent) in enumerate((lr, ent) for lr in (1e-5, 1e-4, 3e-4) for ent in (0.0, 0.01, 0.1)):
        identity = {**SHARED, "algo.lr": lr, "algo.ent_coef": ent, "algo.note": f"{long} arm {i}"}
        lr_cell(sweep / f"ppo_tc-net32c32-seed0-{i}", "ppo_tc", 0, lr, identity, returns=TEN + [-50.0 - i] * 10,
                errors={10: [0.1] * 4, 20: [0.1] * 4})
    figures = []
    monkeypatch.setattr(arms_mod, "_save", lambda fig, out, stem: figures.append(fig) or [])
    assert aggregate_main([str(sweep)]) == 0
    fig = figures[-1]
    ticks = [t.get_text() for t in fig.axes[1].get_xticklabels()]
    assert [t.split("\n")[0] for t in ticks] == [str(i) for i in range(1, 10)]
    key = fig.legends[0]
    labels = [t.get_text().replace("\n", " ") for t in key.get_texts()]
    assert len(labels) == 9 and all(len(t) > 100 for t in labels)
    assert all(len(line) <= arms_mod.ARM_LABEL_WIDTH for t in key.get_texts() for line in t.get_text().split("\n"))
    arm_labels = [t.split(": ", 1)[1].rsplit(" (", 1)[0] for t in labels]
    colours = arm_colours(arm_labels)
    assert [h.get_color() for h in key.legend_handles] == [colours[a] for a in arm_labels]
