"""The code says why, not when: no comment or docstring narrates the project's history ("issue
N", "round N"); the docs and the commits carry that (docs/learning.md, CHANGELOG.md)."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HISTORY = re.compile(r"\b(?:[Ii]ssues?|[Rr]ounds?) #?\d+")
SOURCES = ("fusionrl", "tests", "scripts", "deploy")


def history_lines(root: Path) -> list[str]:
    found = []
    for top in SOURCES:
        for path in sorted((root / top).rglob("*")):
            if path.suffix not in {".py", ".sh", ".yml", ".json5", ".toml"} or not path.is_file():
                continue
            if path.name == Path(__file__).name:
                continue  # its own examples
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if HISTORY.search(line):
                    found.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    return found


def test_no_comment_narrates_history() -> None:
    assert history_lines(REPO) == []


def test_the_check_finds_a_history_comment(tmp_path: Path) -> None:
    (tmp_path / "fusionrl").mkdir()
    (tmp_path / "fusionrl" / "a.py").write_text("x = 1  # fixed in round 8\ny = round(2.5)\n")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "b.py").write_text('"""Issue 13: the pacing."""\n')
    assert history_lines(tmp_path) == [
        "fusionrl/a.py:1: x = 1  # fixed in round 8",
        'tests/b.py:1: """Issue 13: the pacing."""',
    ]
