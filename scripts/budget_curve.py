"""Grips against updates, from `scripts/behind_grips.py --json` records whose recipes are named
``uN`` (the weights after N updates): the behind starts and all starts, each rule's mean over
seeds with its 95% interval, beside the bar (docs/learning.md, "Fusion that fuses").

    python scripts/behind_grips.py --starts S --recipe u10000=E10k ... --json greedy.json
    python scripts/budget_curve.py --rule greedy=greedy.json --rule no-undo=rule.json \\
        --bar behind=90 --bar all=93 --out curve.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def points(record: dict, stratum: str) -> tuple[list[int], list[float], list[float], list[float]]:
    row = record["strata"][stratum]
    names = sorted((k for k in row if k.startswith("u")), key=lambda k: int(k[1:]))
    xs = [int(k[1:]) for k in names]
    return (
        xs,
        [100 * row[k]["grips"] for k in names],
        [100 * row[k]["low"] for k in names],
        [100 * row[k]["high"] for k in names],
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rule", action="append", required=True, help="LABEL=behind_grips.json")
    ap.add_argument("--bar", action="append", default=[], help="STRATUM=PERCENT")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    bars = {k: float(v) for k, v in (b.split("=", 1) for b in args.bar)}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, stratum in zip(axes, ("behind", "all"), strict=True):
        for spec in args.rule:
            label, path = spec.split("=", 1)
            record = json.loads(Path(path).read_text())
            xs, mean, low, high = points(record, stratum)
            seeds = record["strata"][stratum][f"u{xs[0]}"]["seeds"]
            (line,) = ax.plot(xs, mean, marker="o", label=f"{label} ({seeds} seeds)")
            ax.fill_between(xs, low, high, color=line.get_color(), alpha=0.2)
        if stratum in bars:
            ax.axhline(bars[stratum], color="k", ls="--", lw=1, label=f"bar {bars[stratum]:g}%")
        ax.set_title(f"{stratum} starts ({record['strata'][stratum]['starts']})")
        ax.set_xlabel("updates")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    axes[0].set_ylabel("grips the can (%), 95% interval")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
