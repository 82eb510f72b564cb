"""No text in the repository points to a document that is not in it.

The project's reference is docs/ (method, formats, CLI, tutorials, API). An earlier
internal specification was never part of the repository, so citing it (by the
upper-case word below) leaves users with a reference they cannot follow.
"""

from __future__ import annotations

import re
from pathlib import Path

from tests.conftest import REPO

WORD = re.compile(r"\b" + "SP" + r"EC\b")  # split so that this file does not match
PAGE = re.compile(r"docs/([\w/-]+\.md)")


def _texts() -> list[Path]:
    roots = [
        REPO / "src",
        REPO / "tests",
        REPO / "docs",
        REPO / "benchmarks",
        REPO / "examples",
        REPO / "scripts",
    ]
    files = [REPO / "README.md", REPO / "pyproject.toml", REPO / "mkdocs.yml"]
    for root in roots:
        files += [
            p
            for p in root.rglob("*")
            if p.is_file()
            and p.suffix in (".py", ".md", ".sh", ".toml", ".yml", ".json")
        ]
    return files


def test_no_reference_to_the_missing_specification() -> None:
    hits = [
        f"{p.relative_to(REPO)}:{i}"
        for p in _texts()
        for i, line in enumerate(
            p.read_text(encoding="utf-8", errors="replace").splitlines(), 1
        )
        if WORD.search(line)
    ]
    assert not hits, "references to a document not in the repository: " + ", ".join(
        hits[:20]
    )


def test_every_cited_docs_page_exists() -> None:
    missing = {
        f"{p.relative_to(REPO)}: docs/{m}"
        for p in _texts()
        for m in PAGE.findall(p.read_text(encoding="utf-8", errors="replace"))
        if not (REPO / "docs" / m).is_file()
    }
    assert not missing, sorted(missing)


def test_cited_method_sections_exist() -> None:
    """Every "docs/method.md §N.M" and "docs/formats.md §N" names a heading there."""
    heads = {}
    for page in ("method.md", "formats.md"):
        text = (REPO / "docs" / page).read_text()
        heads[page] = set(re.findall(r"^#+ (\d+(?:\.\d+)?)\.? ", text, re.MULTILINE))
    cite = re.compile(r"docs/(method|formats)\.md §(\d+(?:\.\d+)?)")
    bad = {
        f"{p.relative_to(REPO)}: docs/{page}.md §{num}"
        for p in _texts()
        for page, num in cite.findall(p.read_text(encoding="utf-8", errors="replace"))
        if num not in heads[f"{page}.md"]
    }
    assert not bad, sorted(bad)
