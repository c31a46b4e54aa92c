"""Every repository path the documentation names exists.

The pages read are README.md and docs/**/*.md, except CHANGELOG.md (history: it names paths as
they were) and the pages under docs/sweep/ (records that ``fusion report`` wrote for one sweep
each, kept as they were generated; docs/results.md, the current one, is read). A path is a run
of path characters that starts with a top-level folder of the repository (``fusionrl/``,
``tests/``, ...) or is one of the root files, in backticks or in plain prose. A ``:line`` suffix
and trailing punctuation are dropped; a glob (``fusionrl/app/report/*.py``) or a placeholder
(``results/sweep/<name>/``) counts when it matches something.

Not checked: what a command is told to write (the path after ``--out`` or ``--out-dir``), and
the few paths a page names that live outside a checkout on purpose, :data:`NOT_IN_REPO`, each
with its reason.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FOLDERS = ("fusionrl", "tests", "scripts", "deploy", "docs", "results", ".ci")
ROOT_FILES = (
    "README.md",
    "CHANGELOG.md",
    "CITATION.cff",
    "LICENSE",
    "Makefile",
    "pyproject.toml",
    "docker-compose.yml",
    ".dockerignore",
    ".gitignore",
)
# Pages that are not read: history, and records generated for one sweep each.
SKIPPED = ("CHANGELOG.md", "docs/sweep/")

# A path starts after anything that cannot be part of a path (so `x/tests/a` and URLs are not
# taken for `tests/a`) and runs over path characters, globs and <placeholders>; `:` ends it.
_CHARS = r"[\w.*?\[\]<>{}/+-]"
_START = r"(?<![\w./<>-])"
_PATH = re.compile(
    _START
    + r"(?:(?:"
    + "|".join(re.escape(f) for f in FOLDERS)
    + r")/"
    + _CHARS
    + r"*|(?:"
    + "|".join(re.escape(f) for f in ROOT_FILES)
    + r")(?![\w/-]))"
)
_PLACEHOLDER = re.compile(r"<[^<>/]*>|\{[^{}/]*\}")

_OUTPUT = re.compile(r"--out(?:-dir)?[= ]$")

# Paths (and everything under them) that pages name but that need not exist in a checkout.
NOT_IN_REPO: dict[str, str] = {
    "deploy/certs": "written by `fusion certs deploy/certs`, on the reader's machine",
    "deploy/offline/wheels": "the closed-network wheelhouse deploy/build-image.sh fills; ignored",
    "docs/design.md": "a file of rmw_zenoh's repository (docs/robot.md, On zenoh)",
}


def _not_in_repo(path: str) -> bool:
    path = path.rstrip("/")
    return any(path == p or path.startswith(p + "/") for p in NOT_IN_REPO)


def pages(repo: Path) -> list[Path]:
    found = [repo / "README.md", *sorted((repo / "docs").rglob("*.md"))]
    out = []
    for page in found:
        rel = page.relative_to(repo).as_posix()
        if page.is_file() and not any(rel == s or rel.startswith(s) for s in SKIPPED):
            out.append(page)
    return out


def paths_in(text: str) -> list[tuple[int, str]]:
    """(line number, path) for every repository path a page's text names."""
    out = []
    for number, line in enumerate(text.splitlines(), start=1):
        for match in _PATH.finditer(line):
            if _OUTPUT.search(line[: match.start()]):
                continue  # what the command writes
            # `:` is no path character, so a `:line` or `:name` suffix is already left out;
            # what ends a sentence or opens a bracket after the path is prose
            path = match.group(0).rstrip(".,;!?[<{")
            out.append((number, path))
    return out


def exists(repo: Path, path: str) -> bool:
    pattern = _PLACEHOLDER.sub("*", path).rstrip("/")
    if not any(c in pattern for c in "*?["):
        return (repo / pattern).exists()
    try:
        return next(iter(repo.glob(pattern)), None) is not None
    except (ValueError, NotImplementedError):
        return False


def missing(repo: Path | None = None) -> list[str]:
    """``page:line: path`` for every path a page names that is not in the repository."""
    repo = repo or REPO
    bad = []
    for page in pages(repo):
        rel = page.relative_to(repo).as_posix()
        for number, path in paths_in(page.read_text(encoding="utf-8")):
            if _not_in_repo(path) or exists(repo, path):
                continue
            bad.append(f"{rel}:{number}: {path}")
    return bad


def test_every_path_the_docs_name_exists() -> None:
    bad = missing()
    assert not bad, _failure(bad)


def _failure(bad: list[str]) -> str:
    return "paths named in the docs that do not exist (page:line: path):\n" + "\n".join(bad)


def test_the_checker_reports_a_missing_path(tmp_path) -> None:
    """The checker itself, on a made-up repository: a missing path is reported with its page and
    line; a present one, a `:line` suffix, trailing punctuation, a glob, a placeholder, a URL, a
    command's output, an exempted path, CHANGELOG.md's history and docs/sweep/ are not."""
    repo = tmp_path / "repo"
    (repo / "fusionrl" / "core").mkdir(parents=True)
    (repo / "fusionrl" / "core" / "wire.py").write_text("")
    (repo / "docs" / "sweep").mkdir(parents=True)
    (repo / "README.md").write_text(
        "The wire is `fusionrl/core/wire.py:12`, see fusionrl/core/wire.py.\n"
        "Every module: `fusionrl/core/*.py`; one record: `fusionrl/<layer>/wire.py`.\n"
        "Upstream: https://example.org/tests/nowhere.py\n"
        "Written: `fusion eval --out results/new.json`, `fusion sweep --out-dir results/x`; made: "
        "`fusion certs deploy/certs`.\n"
    )
    (repo / "docs" / "page.md").write_text(
        "intro\nthe old place, `fusionrl/actors/arena.py`.\nno match: fusionrl/gone/*.py\n"
    )
    (repo / "docs" / "sweep" / "old.md").write_text("`fusionrl/gone.py`\n")
    (repo / "CHANGELOG.md").write_text("moved `fusionrl/gone.py`\n")
    assert missing(repo) == [
        "docs/page.md:2: fusionrl/actors/arena.py",
        "docs/page.md:3: fusionrl/gone/*.py",
    ]
    failure = _failure(missing(repo))
    assert "docs/page.md:2: fusionrl/actors/arena.py" in failure
