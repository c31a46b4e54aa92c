"""docs/README.md, the documentation's index, names every page under docs/, and every link it
holds leads to a file or folder of the repository."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
INDEX = DOCS / "README.md"

# [text](target) with a relative target (no scheme), the #anchor dropped
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def links(text: str) -> list[str]:
    return [t.split("#", 1)[0] for t in _LINK.findall(text) if "://" not in t and t[0] != "#"]


def index_lines(text: str) -> dict[str, str]:
    """Each linked page of a list item, with the item's text after the link."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"\s*- \[[^\]]*\]\(([^)#\s]+)[^)]*\):?\s*(.*)", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def test_every_page_under_docs_is_in_the_index() -> None:
    linked = {(DOCS / t).resolve() for t in links(INDEX.read_text(encoding="utf-8"))}
    pages = sorted(p for p in DOCS.rglob("*.md") if p != INDEX)
    assert pages, "no pages found under docs/"
    missing = [p.relative_to(REPO).as_posix() for p in pages if p.resolve() not in linked]
    assert not missing, f"pages under docs/ that docs/README.md does not name: {missing}"


def test_every_page_has_its_one_line() -> None:
    lines = index_lines(INDEX.read_text(encoding="utf-8"))
    for page in sorted(p for p in DOCS.rglob("*.md") if p != INDEX):
        rel = page.relative_to(DOCS).as_posix()
        assert lines.get(rel, "").strip(), f"docs/README.md: no line of text for {rel}"


def test_every_link_of_the_index_exists() -> None:
    bad = [t for t in links(INDEX.read_text(encoding="utf-8")) if not (DOCS / t).exists()]
    assert not bad, f"docs/README.md links to what does not exist: {bad}"


def test_the_checks_themselves(tmp_path: Path) -> None:
    text = "- [a.md](a.md): the a page\n- [b](sub/b.md#x)\n[web](https://example.org/c.md)\n"
    assert links(text) == ["a.md", "sub/b.md"]
    assert index_lines(text) == {"a.md": "the a page", "sub/b.md": ""}
