"""The README as a guide (issue 23): small enough to read, no references a user of the repository cannot follow,
every relative link resolving to a file, and the citation metadata GitHub reads (CITATION.cff) well formed."""

import re
from pathlib import Path

import pytest
import yaml

import peglab

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)  # fenced code blocks, whole
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")  # [text](target) and ![alt](target)
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # https:, mailto:, ...


def relative_links(text: str) -> list[str]:
    """The relative link targets of a Markdown text, anchors dropped; code blocks and code spans are not links."""
    prose = INLINE_CODE.sub("", FENCE.sub("", text))
    targets = []
    for target in LINK.findall(prose):
        if EXTERNAL.match(target) or target.startswith("#"):
            continue
        targets.append(target.split("#", 1)[0])
    return targets


def broken_links(md: Path, root: Path = ROOT) -> list[str]:
    """The relative links of `md` that do not name a file inside `root`."""
    bad = []
    for target in relative_links(md.read_text(encoding="utf-8")):
        path = (md.parent / target).resolve()
        if not path.is_file() or not path.is_relative_to(root.resolve()):
            bad.append(target)
    return bad


def test_readme_is_at_most_25_kib():
    size = README.stat().st_size
    assert size <= 25 * 1024, f"README.md is {size} bytes; the guide's budget is {25 * 1024} (move detail to docs/)"


@pytest.mark.parametrize("needle", ["SPEC §", "design §", "../shared"])
def test_readme_and_docs_cite_nothing_outside_the_repository(needle):
    """The guides (README, docs/*.md; docs/results/ holds dated runs' outputs as they were written) point only to
    what a clone holds."""
    found = [f"{md.relative_to(ROOT)}:{n}" for md in (README, *DOCS)
             for n, line in enumerate(md.read_text(encoding="utf-8").splitlines(), 1) if needle in line]
    assert not found, f"{needle!r} (a file users do not have) on {found}"


@pytest.mark.parametrize("md", [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_to_a_file(md):
    assert broken_links(md) == [], f"{md.relative_to(ROOT)} links to missing files"


def test_the_link_check_sees_links_and_skips_code(tmp_path):
    """The checker itself, on a page whose answer is known: two broken links, the rest fine or not links at all."""
    (tmp_path / "there.md").write_text("x")
    (tmp_path / "fig.png").write_bytes(b"")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](there.md) [ok with anchor](there.md#a-section) ![figure](fig.png) [site](https://example.org/x)\n"
        "[anchor only](#top) [missing](gone.md) ![missing figure](nope/fig.png#x)\n"
        "`[not a link](code-span.md)` and the range [0.5, 37.53] (no link)\n"
        "```bash\n[not a link](fenced.md)\n```\n"
        "[a folder is not a file](.)\n")
    assert relative_links(page.read_text()) == ["there.md", "there.md", "fig.png", "gone.md", "nope/fig.png", "."]
    assert broken_links(page, root=tmp_path) == ["gone.md", "nope/fig.png", "."]


def test_the_readme_links_the_lab_notebook_and_the_recipes():
    """The notebook moved out of the README keeps a link from it: learning, performance, reproducing, the recipes."""
    links = set(relative_links(README.read_text(encoding="utf-8")))
    for page in ["docs/learning.md", "docs/performance.md", "docs/reproducing.md", "docs/architecture.md",
                 "docs/outputs.md", "docs/protocol.md", "CITATION.cff", "LICENSE"]:
        assert page in links, f"README.md does not link {page}"


def test_citation_cff_names_the_software_and_the_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0"
    assert cff["title"] == "peglab"
    assert cff["license"] == "MIT"
    assert str(cff["version"]) == peglab.__version__
    assert cff["authors"], "the software needs authors"
    paper = cff["preferred-citation"]
    assert paper["title"] == "Example When Local Optimal Policies Contain Unstable Control"
    assert [a["family-names"] for a in paper["authors"]] == ["Song", "Slotine", "Pham"]


def test_license_is_mit():
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License")
    assert "Copyright (c) 2026 the peglab developers" in text


def test_running_md_says_tinys_wide_budget_as_tiny_yaml_sets_it():
    """docs/running.md quotes scale=tiny's budget for its widest cells: the numbers are conf/scale/tiny.yaml's."""
    import re

    import yaml

    wide = yaml.safe_load((ROOT / "conf" / "scale" / "tiny.yaml").read_text())["wide"]
    text = (ROOT / "docs" / "running.md").read_text()
    quoted = re.findall(r"`scale\.wide`'s (\d+) episodes on (\d+) envs", text)
    assert quoted and all((int(e), int(n)) == (wide["episodes"], wide["num_envs"]) for e, n in quoted), quoted
