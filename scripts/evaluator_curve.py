"""A run's learning curve, as its evaluator published it, in the records `fusion curves` reads.

    .venv/bin/python scripts/evaluator_curve.py runs/reproduce/repro-acc-dp --sensors robot \
        --out docs/learning/runs/refine-student__seed0.jsonl

Reads ``RUN/stats.jsonl`` (every stats record of a `fusion train` or `fusion refine` run), keeps
one evaluator record per evaluated learner step and writes one JSON line per step with
``update``, ``wall_s`` (seconds since the run's first record), ``within_10cm``,
``success_rate``, ``median_return``, ``normalised_score`` and ``median_final_distance_m``. With
``--sensors robot`` it takes ``evaluator/robot/*``, the figures of a further sensor set of
``evaluator.sensors`` (fusion refine evaluates all and robot); without it, the plain
``evaluator/*`` ones. docs/learning.md draws the refinement's curves from these files.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FIELDS = (
    "within_10cm",
    "success_rate",
    "median_return",
    "normalised_score",
    "median_final_distance_m",
)


def curve(stats: Path, sensors: str | None) -> list[dict[str, float]]:
    """One record per evaluated step, in step order; the first record seen for a step wins."""
    prefix = f"evaluator/{sensors}/" if sensors else "evaluator/"
    out: dict[int, dict[str, float]] = {}
    t0: float | None = None
    with stats.open() as f:
        for line in f:
            rec = json.loads(line)
            t = rec.get("time_s")
            if t0 is None and isinstance(t, int | float):
                t0 = float(t)
            step = rec.get("evaluator/learner_step")
            if step is None or step in out or f"{prefix}within_10cm" not in rec:
                continue
            row: dict[str, float] = {"update": int(step)}
            row["wall_s"] = round(float(t) - t0, 1) if isinstance(t, int | float) and t0 else 0.0
            row.update({name: float(rec[f"{prefix}{name}"]) for name in FIELDS})
            out[int(step)] = row
    return [out[k] for k in sorted(out)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder holding stats.jsonl")
    parser.add_argument("--sensors", default=None, help="a further sensor set, e.g. robot")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = curve(args.run / "stats.jsonl", args.sensors)
    if not rows:
        raise SystemExit(f"{args.run}/stats.jsonl has no evaluator records for {args.sensors}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print(f"wrote {len(rows)} evaluations to {args.out}")


if __name__ == "__main__":
    main()
