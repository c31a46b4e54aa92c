"""The README's headline figures against the records they cite.

README.md gives one `make run` time and one results table; each figure names its record, a file
of the repository: a markdown page whose paragraph with the run's date stamp (``2026-12-22,
13:54-14:00 UTC``) states the figures, or a run's ``summary.json``. This test reads both sides
and fails on any figure the record does not give, rounded as the README rounds it; and on a
second results table or a second `make run` time, which is how the README used to drift (four
times and three tables of older recipes at once). A figure the README quotes beside a record
row, the robot side's loss figure, is held against its table too.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"

DURATION = re.compile(r"\b(\d+) min (\d+) s\b")
ANY_MINUTES = re.compile(r"\b\d+(?:\.\d+)?\s*(?:min|minutes?)\b")
STAMP = re.compile(r"\d{4}-\d{2}-\d{2},\s*\d{2}:\d{2}-\d{2}:\d{2} UTC")
RECORD_PATH = re.compile(r"(?:docs|results)/[\w./+-]+\.(?:md|json)")
NUMBER = re.compile(r"-?\d+(?:\.\d+)?")
# the columns of a results table, and the words that make a table one
RESULT_HEADERS = ("median return", "within 10 cm", "grips")


def _flat(text: str) -> str:
    return re.sub(r"\s+", " ", text.replace("**", "")).strip()


def paragraphs(text: str) -> list[str]:
    return [_flat(p) for p in re.split(r"\n\s*\n", text) if p.strip()]


def tables(text: str) -> list[list[list[str]]]:
    """Every markdown table of a page: its rows (header first, the rule line dropped) as cells."""
    found: list[list[list[str]]] = []
    rows: list[list[str]] = []
    for line in [*text.splitlines(), ""]:
        if line.lstrip().startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(re.fullmatch(r":?-{3,}:?", c) for c in cells):
                rows.append(cells)
        elif rows:
            found.append(rows)
            rows = []
    return found


def result_tables(text: str) -> list[list[list[str]]]:
    return [t for t in tables(text) if any(h in c.lower() for c in t[0] for h in RESULT_HEADERS)]


def record_paragraph(record: Path, stamp: str) -> str:
    """The one paragraph of a markdown record that states the `make run` of ``stamp``."""
    want = _flat(stamp)
    hits = [p for p in paragraphs(record.read_text()) if want in p and "make run" in p]
    assert len(hits) == 1, f"{record}: {len(hits)} paragraphs state the `make run` of {stamp}"
    return hits[0]


def _decimals(text: str) -> int:
    return len(text.split(".", 1)[1]) if "." in text else 0


def same(readme_cell: str, value: float, scale: float = 1.0) -> bool:
    """The README's cell is the record's value, rounded as the cell gives it."""
    m = NUMBER.search(readme_cell)
    assert m, f"no figure in {readme_cell!r}"
    shown = m.group(0)
    return round(value * scale, _decimals(shown)) == float(shown)


# --- the README's side ---------------------------------------------------------------------


def readme() -> str:
    return README.read_text(encoding="utf-8")


def test_the_readme_gives_one_make_run_time() -> None:
    text = readme()
    assert len(DURATION.findall(text)) == 1, (
        "README.md must give exactly one `make run` time (N min N s); older ones belong in "
        f"docs/learning.md, History: {DURATION.findall(text)}"
    )
    assert len(ANY_MINUTES.findall(text)) == 1, (
        f"README.md gives other durations in minutes: {ANY_MINUTES.findall(text)}"
    )


def test_the_make_run_time_is_the_records() -> None:
    para = next(p for p in paragraphs(readme()) if DURATION.search(p))
    assert "make run" in para
    paths, stamps = RECORD_PATH.findall(para), STAMP.findall(para)
    assert paths and stamps, f"the `make run` time names no record and date: {para}"
    record = record_paragraph(REPO / paths[0], stamps[0])
    shown = DURATION.search(para)
    assert shown is not None
    given = [m.group(0) for m in DURATION.finditer(record)]
    assert given == [shown.group(0)], f"{paths[0]} gives {given}, README.md {shown.group(0)}"


def test_the_readme_has_one_results_table() -> None:
    found = result_tables(readme())
    assert len(found) == 1, (
        f"README.md must have exactly one results table, found {len(found)}: "
        f"{[t[0] for t in found]}"
    )


def _rows() -> list[dict[str, str]]:
    (table,) = result_tables(readme())
    header = [h.lower() for h in table[0]]
    rows = [dict(zip(header, r, strict=True)) for r in table[1:]]
    last = ""
    for row in rows:  # "the same": the record of the row above
        cell = row["record"]
        if cell.lower().startswith("the same"):
            row["record"] = last
        last = row["record"]
    return rows


def _column(row: dict[str, str], word: str) -> str:
    (key,) = [k for k in row if word in k]
    return row[key]


def test_both_rules_are_labelled_and_the_start_set_is_named() -> None:
    rows = _rows()
    trained = [r for r in rows if "late-acc" in r["policy"] or "same weights" in r["policy"]]
    assert sorted(r["action rule"] for r in trained) == ["greedy", "no-undo"]
    para = [p for p in paragraphs(readme()) if "final table" in p]
    assert para and "100 shipped starts" in para[0]


# --- the records' side ---------------------------------------------------------------------

# A markdown record gives a rule's figures as "median / within% [within 10 cm] / grips%":
_MD_RULE = {
    "greedy": r"greedy (-?\d+\.\d+) / (\d+(?:\.\d+)?)% within 10 cm / (\d+(?:\.\d+)?)% grips",
    "no-undo": r"under the rule (-?\d+\.\d+) / (\d+(?:\.\d+)?)% / (\d+(?:\.\d+)?)%",
}
# A summary.json gives each policy's under evaluation.<key>:
_JSON_POLICY = {"standing still": "stand_still", "random": "random", "scripted": "scripted"}


def _from_markdown(path: Path, row: dict[str, str]) -> tuple[float, float, float]:
    stamps = STAMP.findall(row["record"])
    assert stamps, f"a markdown record needs the run's date stamp: {row['record']!r}"
    para = record_paragraph(path, stamps[0])
    assert "shipped starts" in para
    m = re.search(_MD_RULE[row["action rule"]], para)
    assert m, f"{path}: no {row['action rule']} figures in {para}"
    median, within, grips = (float(g) for g in m.groups())
    return median, within / 100, grips / 100


def _from_summary(path: Path, row: dict[str, str]) -> tuple[float, float, float]:
    ev = json.loads(path.read_text())["evaluation"]
    assert ev["episodes"] == 100 and ev["sensors"] == "all"
    policy = row["policy"].lower()
    keys = [k for word, k in _JSON_POLICY.items() if word in policy]
    if not keys:  # the trained policy
        keys = ["no_undo" if row["action rule"] == "no-undo" else "policy"]
    (key,) = keys
    if key == "stand_still":  # its shares are kept with the quality figures
        q = ev["quality"]
        median = ev["stand_still"]["median_return"]
        return median, q["stand_still_within_10cm"], q["stand_still_success_rate"]
    e = ev[key]
    return e["median_return"], e["within_10cm"], e["success_rate"]


def _mismatches(row: dict[str, str]) -> list[str]:
    paths = RECORD_PATH.findall(row["record"])
    if not paths:
        return [f"{row['policy']}: names no record file"]
    path = REPO / paths[0]
    if not path.is_file():
        return [f"{row['policy']}: {paths[0]} does not exist"]
    read = _from_markdown if path.suffix == ".md" else _from_summary
    median, within, grips = read(path, row)
    bad = []
    for word, value, scale in (
        ("median", median, 1),
        ("within", within, 100),
        ("grips", grips, 100),
    ):
        cell = _column(row, word)
        if not same(cell, value, scale):
            bad.append(
                f"{row['policy']} ({row['action rule'] or '-'}): {word} {cell}, "
                f"{paths[0]} gives {value * scale:g}"
            )
    return bad


def test_every_figure_of_the_table_is_its_records() -> None:
    rows = _rows()
    assert len(rows) >= 3
    bad = [m for row in rows for m in _mismatches(row)]
    assert not bad, "README.md's results table against its records:\n" + "\n".join(bad)


def test_the_robot_sides_loss_figure_is_its_tables() -> None:
    para = next(p for p in paragraphs(readme()) if "results/robot/table.md" in p)
    m = re.search(
        r"grips in (\d+)% of the 100 shipped starts against (\d+)% "
        r"\(record: `results/robot/table.md`, the row \"([^\"]+)\"\)",
        para,
    )
    assert m, para
    acc_dp, late_acc, label = m.groups()
    (table,) = tables((REPO / "results/robot/table.md").read_text())
    header = table[0]
    (row,) = [r for r in table[1:] if r[0] == label]
    cell = dict(zip(header, row, strict=True))
    assert cell["acc-dp"].split("/")[0].strip() == f"{acc_dp}%"
    assert cell["late-acc"].split("/")[0].strip() == f"{late_acc}%"


def test_the_checks_catch_a_wrong_figure() -> None:
    """The comparison itself: a cell one digit off fails, a correctly rounded one passes."""
    assert same("-7.19", -7.19)
    assert same("65%", 0.65, 100)
    assert same("-30.25", -30.246658256138822)
    assert not same("-30.24", -30.246658256138822)
    assert not same("62%", 0.61, 100)
    two = (
        "| policy | grips |\n| --- | ---: |\n| a | 1% |\n\ntext\n\n"
        "| b | within 10 cm |\n| --- | --- |\n"
    )
    assert len(result_tables(two)) == 2
