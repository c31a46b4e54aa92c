"""Learning curves of ``fusion probe`` runs (docs/learning.md): plots and time-to-quality.

Each input is a JSON-lines file of probe records; the label is the file's stem up to the first
``__`` (``n3-g95__seed1.jsonl`` and ``n3-g95__seed2.jsonl`` are two seeds of one recipe, drawn
in one colour, their mean bold).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

__all__ = ["load_curves", "plot_curves", "summarize_curves"]

METRICS = (
    ("within_10cm", "share within 10 cm"),
    ("success_rate", "grips the can"),
    ("median_return", "median return"),
)


def load_curves(paths: list[Path]) -> dict[str, list[list[dict[str, Any]]]]:
    """recipe label -> one list of records per seed file."""
    out: dict[str, list[list[dict[str, Any]]]] = defaultdict(list)
    for path in paths:
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        if rows:
            out[path.stem.split("__")[0]].append(rows)
    return dict(out)


def _first(rows: list[dict[str, Any]], key: str, level: float, unit: str) -> float | None:
    for r in rows:
        if r[key] >= level:
            return float(r[unit])
    return None


def summarize_curves(curves: dict[str, list[list[dict[str, Any]]]]) -> list[dict[str, Any]]:
    """One row per recipe: seeds, final figures (mean over seeds) and the first update and
    wall time at which a seed reached 25% and 50% within 10 cm and grips (median over seeds,
    None when a seed never did)."""
    table = []
    for label, runs in curves.items():
        finals = [r[-1] for r in runs]
        row: dict[str, Any] = {
            "recipe": label,
            "seeds": len(runs),
            "updates": min(int(f["update"]) for f in finals),
        }
        for key, _ in METRICS:
            row[key] = sum(float(f[key]) for f in finals) / len(finals)
        for key in ("within_10cm", "success_rate"):
            for level in (0.25, 0.5):
                for unit in ("update", "wall_s"):
                    hits = [_first(r, key, level, unit) for r in runs]
                    got = sorted(h for h in hits if h is not None)
                    name = f"{unit}_to_{int(level * 100)}pct_{key}"
                    row[name] = got[len(got) // 2] if len(got) == len(hits) else None
        table.append(row)
    return table


def plot_curves(curves: dict[str, list[list[dict[str, Any]]]], out: Path) -> Path:
    """One figure: each metric against learner updates, every seed thin, the mean bold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(6 * len(METRICS), 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, (label, runs) in enumerate(curves.items()):
        colour = colours[n % len(colours)]
        for ax, (key, title) in zip(axes, METRICS, strict=True):
            for rows in runs:
                ax.plot(
                    [r["update"] for r in rows],
                    [r[key] for r in rows],
                    color=colour,
                    lw=0.7,
                    alpha=0.45,
                )
            steps = sorted({r["update"] for rows in runs for r in rows})
            mean = []
            for s in steps:
                vals = [r[key] for rows in runs for r in rows if r["update"] == s]
                mean.append(sum(vals) / len(vals))
            ax.plot(steps, mean, color=colour, lw=2, label=f"{label} ({len(runs)} seeds)")
            ax.set(title=title, xlabel="learner updates")
    axes[0].legend(fontsize=7, loc="upper left")
    for ax in axes[:2]:
        ax.set_ylim(-0.02, 1.02)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
