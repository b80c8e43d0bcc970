"""The docs a newcomer reads: a short README that links every page under docs/, and no link that leads
nowhere. (docs/benchmarks.md's numbers are checked against the results by test_benchmarks_report.py.)"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
DOCS = REPO / "docs"
MAX_README_LINES = 150
LINK = re.compile(r"\]\(([^)\s]+)\)")


def relative_links(page: Path) -> list[tuple[str, str]]:
    """(target path, anchor) of every link in ``page`` that is not a web address."""
    links = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        links.append((path, anchor))
    return links


def anchors(page: Path) -> set[str]:
    """GitHub's anchors for the page's headings: lower case, punctuation dropped, spaces as dashes."""
    out = set()
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            out.add(re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", title)))
    return out


def test_the_readme_is_short() -> None:
    lines = len(README.read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_README_LINES, f"README.md has {lines} lines; details belong under docs/"


def test_the_readme_links_every_docs_page() -> None:
    linked = {(README.parent / path).resolve() for path, _ in relative_links(README)}
    pages = sorted(DOCS.glob("*.md"))
    assert pages, "docs/ holds no pages"
    missing = [page.name for page in pages if page.resolve() not in linked]
    assert not missing, f"README.md does not link {missing}"


def test_every_relative_link_and_anchor_resolves() -> None:
    broken = []
    for page in [README, REPO / "CHANGELOG.md", *sorted(DOCS.glob("*.md"))]:
        for path, anchor in relative_links(page):
            target = (page.parent / path).resolve() if path else page
            if not target.exists():
                broken.append(f"{page.name}: {path}")
            elif anchor and target.suffix == ".md" and anchor not in anchors(target):
                broken.append(f"{page.name}: {path}#{anchor}")
    assert not broken, "links that lead nowhere:\n  " + "\n  ".join(broken)


def test_the_link_checker_catches_a_broken_link(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("# A title\n[ok](page.md#a-title) [gone](nowhere.md) [web](https://example.org)\n")
    assert relative_links(page) == [("page.md", "a-title"), ("nowhere.md", "")]
    assert anchors(page) == {"a-title"}
