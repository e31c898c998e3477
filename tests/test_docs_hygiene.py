"""The code cites only what a clone holds, and keeps its measurements in docs/ (issue 34).

SPEC.md and the C-PPO design note live outside the repository, so "SPEC §3" or "design §4.1" in a docstring points
nowhere: the code cites docs/*.md or the paper's sections instead. Measurements and their dates belong in
docs/performance.md and docs/results/, not in docstrings or config comments: the code says why, docs/ says what was
measured when. torch-free, file reads only.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CITATIONS = ("SPEC §", "SPEC.md", "design §", "design/cppo.md", "design note", "../shared")
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")


def sources(*globs: str) -> list[Path]:
    return sorted(p for g in globs for p in ROOT.glob(g) if p.is_file())


def hits(files: list[Path], match) -> list[str]:
    return [f"{p.relative_to(ROOT)}:{n}: {line.strip()}" for p in files
            for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if match(line)]


def test_there_is_code_to_check():
    assert len(sources("peglab/**/*.py")) > 30 and sources("conf/**/*.yaml")


@pytest.mark.parametrize("needle", CITATIONS)
def test_code_and_config_cite_nothing_outside_the_repository(needle):
    files = sources("peglab/**/*.py", "benchmarks/*.py", "conf/**/*.yaml", "Makefile")
    found = hits(files, lambda line: needle in line)
    assert not found, f"{needle!r} names a file a clone does not have (cite docs/*.md or the paper's section):\n" \
        + "\n".join(found)


def test_no_dates_in_code_or_config():
    """A dated measurement goes to docs/performance.md (or docs/results/); the code keeps the reason."""
    files = sources("peglab/**/*.py", "benchmarks/*.py", "conf/**/*.yaml", "Makefile")
    found = hits(files, DATE.search)
    assert not found, "dates in code or config comments (move the measurement to docs/performance.md):\n" \
        + "\n".join(found)


def test_the_date_pattern_matches_a_date_and_not_a_range():
    assert DATE.search("measured 2026-12-18, 2 cores") and not DATE.search("episodes 2000-4000, 0.5-1.5")
