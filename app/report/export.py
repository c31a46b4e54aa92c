"""A run folder cut down to what the report reads, small enough to commit."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["export_run"]


# What an exported run keeps of its stats: the learner's Fig. 3 series and the evaluator's curve.
_EXPORTED = {
    "learner": ("learner/learner_steps", "learner/avg_max_q", "learner/loss", "learner/lr"),
    "evaluator": (
        "evaluator/learner_step",
        "evaluator/success_rate",
        "evaluator/within_10cm",
        "evaluator/median_return",
        "evaluator/normalised_score",
        "evaluator/best_learner_step",
    ),
}


def export_run(run: str | Path, dest_root: str | Path) -> Path:
    """Copy what the report needs of a run folder into ``dest_root/<run name>/``: small enough
    to commit, so that `fusion report --runs dest_root` rebuilds the training table and Fig. 3
    from the repository alone.

    Kept: ``summary.json`` and ``config.toml`` as they are, and ``scalars.jsonl``: the stats
    records of the learner (step, avg max Q, loss, learning rate) and of the evaluator (its
    learning curve), each with only those fields and only when they changed. Checkpoints,
    replay snapshots, logs and TensorBoard files stay behind.
    """
    from fusion.fileio import atomic_write_text

    src = Path(run)
    if not (src / "summary.json").is_file():
        raise FileNotFoundError(f"{src}: no summary.json (not a finished `fusion train` run)")
    dest = Path(dest_root) / src.name
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("summary.json", "config.toml"):
        if (src / name).is_file():
            atomic_write_text(dest / name, (src / name).read_text())
    lines: list[str] = []
    last: dict[str, tuple[Any, ...]] = {}
    stats = src / "stats.jsonl"
    for line in stats.read_text().splitlines() if stats.is_file() else []:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a crash
        fields_ = _EXPORTED.get(str(rec.get("role"))) if isinstance(rec, dict) else None
        if not fields_ or fields_[0] not in rec:
            continue
        kept = {
            k: round(v, 6) if isinstance(v, float) else v for k, v in rec.items() if k in fields_
        }
        key = tuple(kept.values())
        if last.get(rec["role"]) == key:
            continue  # the same figures republished each stats period
        last[rec["role"]] = key
        lines.append(json.dumps({"role": rec["role"], **kept}))
    atomic_write_text(dest / "scalars.jsonl", "\n".join(lines) + ("\n" if lines else ""))
    return dest
