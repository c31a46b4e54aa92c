"""The suite's own layout: the test folders are no packages, so pytest imports each test module
by its file name alone, and two test files with one name stop the whole suite at collection
("import file mismatch"). This test names them instead."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]


def test_no_two_test_modules_share_a_file_name() -> None:
    by_name: dict[str, list[str]] = defaultdict(list)
    for path in TESTS.rglob("*.py"):
        if path.name.startswith("test_") or path.name == "conftest.py":
            by_name[path.name].append(str(path.relative_to(TESTS)))
    # conftest.py is imported per folder by pytest itself; only one exists here
    clashes = {name: paths for name, paths in by_name.items() if len(paths) > 1}
    assert not clashes, f"test modules that share a file name: {clashes}"
