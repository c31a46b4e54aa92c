"""No page states the presets' budgets of the earlier recipes (docs/learning.md) as current.

Under the earlier recipes `make run` (the `local` preset) trained 60,000 updates and
`--preset quality` 150,000; since, 35,000 and 90,000 (`fusionrl/core/config/presets.py`). The
pages a user reads for what the commands do today are checked whole: README.md, docs/README.md,
docs/training.md, docs/experiments.md, docs/cli.md and docs/developers.md, and the opening
summary of docs/learning.md (the rest of that page is the research, screen by screen, and its
"History" section the figures of earlier recipes: both name the old budgets as what they were). Any
section titled "History" of a checked page is left out too. In what is checked, a sentence may
name 60,000 or 150,000 only beside a marker that dates it (:data:`DATED`: "until" or "before"
the numbered research step that changed them, or "earlier recipe").
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PAGES = (
    "README.md",
    "docs/README.md",
    "docs/training.md",
    "docs/experiments.md",
    "docs/cli.md",
    "docs/developers.md",
)
OPENING_ONLY = ("docs/learning.md",)

OLD_BUDGET = re.compile(r"(?<![\d,.])(?:60,000|150,000|60000|150000)(?![\d,])")
DATED = re.compile(r"(?:until|before) round [78]\b|round [8] of|earlier recipe", re.I)


def _without_history(text: str) -> str:
    """The page less every section titled History (to the next heading of its level or above)."""
    out, skip_level = [], 0
    for line in text.splitlines():
        m = re.match(r"(#+)\s+(.*)", line)
        if m:
            level = len(m.group(1))
            if skip_level and level <= skip_level:
                skip_level = 0
            if not skip_level and m.group(2).strip().lower().startswith("history"):
                skip_level = level
        if not skip_level:
            out.append(line)
    return "\n".join(out)


def _opening(text: str) -> str:
    """A page's text before its first section heading."""
    return re.split(r"^## ", text, maxsplit=1, flags=re.M)[0]


def _sentences(text: str) -> list[str]:
    flat = re.sub(r"\s+", " ", text)
    return re.split(r"(?<=[.;:!?])\s+(?=[A-Z`(*\-|])", flat)


def stale(text: str) -> list[str]:
    """The sentences that name an old budget with nothing to date it."""
    return [s for s in _sentences(text) if OLD_BUDGET.search(s) and not DATED.search(s)]


def _checked() -> list[tuple[str, str]]:
    out = [(p, _without_history((REPO / p).read_text(encoding="utf-8"))) for p in PAGES]
    out += [(p, _opening((REPO / p).read_text(encoding="utf-8"))) for p in OPENING_ONLY]
    return out


def test_no_page_states_the_old_budgets_as_current() -> None:
    bad = [f"{page}: {s[:200]}" for page, text in _checked() for s in stale(text)]
    assert not bad, "the earlier recipes' budgets (60,000 / 150,000) stated as current:\n" + (
        "\n".join(bad)
    )


def test_the_presets_are_what_the_pages_say() -> None:
    """The figures the pages give as current are the presets' own."""
    from fusionrl.core.config.presets import LOCAL_PRESET, QUALITY_PRESET

    assert LOCAL_PRESET["learner"]["total_updates"] == 35_000
    assert QUALITY_PRESET["learner"]["total_updates"] == 90_000
    training = (REPO / "docs/training.md").read_text(encoding="utf-8")
    assert "preset `local`, 35,000" in re.sub(r"\s+", " ", training)
    assert "90,000 updates" in training


def test_the_check_itself() -> None:
    assert stale("`make run` trains 60,000 updates. It is fast.") == [
        "`make run` trains 60,000 updates."
    ]
    assert stale("It trained 60,000 updates under the earlier recipe.") == []
    assert stale("The bench ran 1,160,000 steps and 60.000 s.") == []
    page = "# P\nok\n## History\nmake run trained 60,000 updates.\n## Next\nfine\n"
    assert stale(_without_history(page)) == []
    assert "fine" in _without_history(page)
