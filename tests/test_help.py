"""`peglab --help` (peglab/cli/help.py): the groups in natural order, every key with its default and its YAML
comment, the subcommands, examples; torch-free; Hydra's other flags untouched."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from peglab import conf_dir
from peglab.cells import identity
from peglab.cli import help as cli_help
from peglab.cli.compose import group_defaults
from peglab.cli.main import SUBCOMMANDS

ROOT = Path(__file__).resolve().parents[1]


def peglab(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peglab", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def help_text() -> str:
    res = peglab("--help")
    assert res.returncode == 0, res.stderr
    return res.stdout


def flat(text: str) -> str:
    """The text with every run of blanks (the wrapping) as one space."""
    return " ".join(text.split())


def test_groups_list_their_options_in_natural_order_with_each_files_first_comment_line(help_text):
    lines = help_text.splitlines()
    assert "net: 16, 32, 64, 128, 256, 512, 512c32  (default: 32)" in lines
    assert "algo: cppo, cppo_lam, cppo_robust, pi, ppo, ppo_tc  (default: ppo_tc)" in lines
    assert "scale: paper, paper5000, quick, tiny, workstation  (default: tiny)" in lines
    assert "env: motor, peg  (default: peg)" in lines
    assert "experiment: generalization, landscape, overfitting, stability, terminal_constraint  (default: none)" \
        in lines
    text = flat(help_text)
    # each option's leading comment: its first sentence, the option's name not repeated
    assert "512c32 the overfitting experiment's last row: a 3x512 actor with a 3x32 critic (the paper's V-E-3)." \
        in text
    assert "peg The peg-touching task (the paper's V-A; docs/protocol.md)." in text
    assert "landscape The paper's Fig. 1(a) made real" in text  # `Fig. 1` ends no sentence
    assert "@package" not in text


def test_every_key_shows_its_default_and_its_yaml_comment(help_text):
    text = flat(help_text)
    assert ("final_window=5 final error = mean of ||e_k|| over the last this-many steps of a test trajectory "
            "(docs/protocol.md)") in text
    # a comment continued on the next lines is joined
    assert "seed=0 training seed: network init" in text and "(there is no `seeds` key)" in text
    assert "env.dt=0.002 s, 500 Hz sampling" in text  # a group option's key, under its section
    assert "env.shift.tau_rel=0.5 tau_i = tau_i^n (1 + U[-tau_rel, tau_rel])" in text  # nested two deep
    assert "algo.lr=1.0e-4 Adam learning rate, constant" in text
    assert "net.critic=${.actor} hidden width of the critic" in text
    assert "audit.*  (conf/config.yaml)  the stability audit at every evaluation mark" in help_text
    assert "scale.*  (scale=tiny: conf/scale/tiny.yaml)" in help_text
    for name, (_, _, line) in SUBCOMMANDS.items():
        assert flat(f"{name} {line}") in text
    assert "peglab status outputs" in text and "peglab -m seed=0,1" in text


@pytest.mark.parametrize("choices", [(), ("algo=pi", "net=512c32"), ("scale=paper",)])
def test_the_keys_listed_are_the_keys_hydra_composes(choices):
    """No key missing, none invented: the help's keys are the composed config's, for these group options."""
    listed = cli_help.keys(*_chosen(choices))
    shown = {e.key for entries in listed.values() for e in entries if e.value is not None}
    picked = dict(c.split("=") for c in choices)
    composed = group_defaults(tuple((g, picked.get(g, d)) for g, d in
                                    (("env", "peg"), ("algo", "ppo_tc"), ("net", "32"), ("scale", "tiny"))))
    assert shown == set(identity.flatten(composed)) - {"experiment"}


def _chosen(argv):
    import yaml

    root = conf_dir()
    groups = cli_help.options(root)
    config = cli_help.parse((root / "config.yaml").read_text())
    defaults = cli_help.group_choices(yaml.safe_load((root / "config.yaml").read_text())["defaults"])
    return cli_help.chosen(list(argv), defaults, groups), config, groups


def test_help_lists_every_key_of_a_section_a_dataclass_holds():
    """algo=cppo's `constraint: {}` takes ConstraintConfig's defaults: the page lists each key with its default and
    the comment beside it in peglab/algos/cppo.py; cppo_robust's own values replace two of them."""
    import dataclasses

    from peglab.algos.cppo import ConstraintConfig

    text = flat(peglab("-h", "algo=cppo").stdout)
    for f in dataclasses.fields(ConstraintConfig):
        assert f"algo.constraint.{f.name}=" in text, f.name
    assert ("algo.constraint.h_lo=[0.5, 0.01] lower slope bounds (x, f): strict contraction and a unique goal "
            "equilibrium (docs/cppo-variants.md)") in text
    assert "algo.constraint.certify_for=train train: K_sur" in text
    robust = flat(peglab("-h", "algo=cppo_robust").stdout)
    assert "algo.constraint.certify_for=shifted" in robust and "algo.constraint.h_lo=[0.5, 0.01]" in robust
    assert "algo.constraint.h_lo" not in flat(peglab("-h", "algo=ppo_tc").stdout)  # null there: no keys


def test_help_for_chosen_options_and_a_preset():
    res = peglab("-h", "algo=cppo_robust", "experiment=stability")
    assert res.returncode == 0, res.stderr
    text = flat(res.stdout)
    assert "algo.* (algo=cppo_robust: conf/algo/cppo_robust.yaml)" in text
    assert "algo.name=cppo_robust" in text and "algo.constraint.theta=[0.982, 0.971] h_hi = 19.99 (x)" in text
    assert "algo.lr=1.0e-4 Adam learning rate" in text  # from ppo_tc.yaml, through cppo.yaml's defaults list
    assert "name=paper the shared pool of cells" in text  # the preset's value and its comment
    assert "(default: none, shown: stability)" in text
    bad = peglab("--help", "algo=nope")
    assert bad.returncode == 2
    assert bad.stderr.strip() == ("peglab: error: algo=nope is not an option of the algo group; allowed: cppo, "
                                  "cppo_lam, cppo_robust, pi, ppo, ppo_tc")


def test_help_imports_no_torch_and_hydras_flags_still_work():
    code = ("import sys; sys.argv = ['peglab', '--help']\n"
            "from peglab.cli import entry\n"
            "try:\n    entry()\nexcept SystemExit as exc:\n    assert exc.code == 0, exc.code\n"
            "print('TORCH', 'torch' in sys.modules, file=sys.stderr)")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "TORCH False" in res.stderr and "net: 16, 32, 64" in res.stdout
    hydra_help = peglab("--hydra-help")
    assert hydra_help.returncode == 0 and "--cfg,-c" in hydra_help.stdout  # Hydra's own flags
    cfg = peglab("--cfg", "job", "algo=cppo")
    assert cfg.returncode == 0 and "final_window: 5" in cfg.stdout and "name: cppo" in cfg.stdout


def test_the_comment_parser_reads_keys_nesting_continuations_and_skips_blocks():
    doc = cli_help.parse(
        "# the header\n"
        "# second line\n"
        "a: 1  # one\n"
        "  # and more\n"
        "s:  # a section\n"
        "  b: 'x # not a comment'  # the b\n"
        "  t:\n"
        "    c: [1, 2]\n"
        "  d: true\n"
        "text: |\n"
        "  looks: like a key\n"
        "items:\n"
        "  - e: 3\n"
        "f: ${x}#y\n")
    assert doc.header == ["the header", "second line"]
    got = {k: (e.value, e.comment) for k, e in doc.entries.items()}
    assert got == {"a": ("1", "one and more"), "s": (None, "a section"), "s.b": ("'x # not a comment'", "the b"),
                   "s.t": (None, ""), "s.t.c": ("[1, 2]", ""), "s.d": ("true", ""), "text": ("|", ""),
                   "items": (None, ""), "f": ("${x}#y", "")}


def test_natural_order_puts_numbers_first_numerically():
    assert sorted(["128", "16", "512c32", "256", "32", "512", "64", "big"], key=cli_help.natural_key) == \
        ["16", "32", "64", "128", "256", "512", "512c32", "big"]


@pytest.mark.parametrize("needle", ["SPEC §", "design §", "design/", "../shared"])
def test_no_config_comment_cites_a_document_users_do_not_have(needle):
    """`peglab --help` prints every option's YAML comments: they point to docs/ and the paper, nothing else."""
    found = [f"{p.relative_to(conf_dir())}:{n}" for p in sorted(conf_dir().rglob("*.yaml"))
             for n, line in enumerate(p.read_text().splitlines(), 1) if needle in line]
    assert not found, f"conf/ comments cite {needle!r}: {found}"
