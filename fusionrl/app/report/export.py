"""A run folder cut down to what the report reads, small enough to commit."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["MAX_GAP_S", "export_run"]

MAX_GAP_S = 60.0  # stats come every second or two; a longer silence is a stopped run

# What an exported run keeps of its stats: the learner's Fig. 3 series and the evaluator's curve.
# Each kept record also gets ``wall_s``: the run's active seconds since its first record.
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

    Kept: ``summary.json`` and ``config.toml`` as they are but for absolute paths inside the
    current folder (the checkout the records are committed to), written relative to it, and
    ``scalars.jsonl``: the stats records of the learner (step, avg max Q, loss, learning rate)
    and of the evaluator (its learning curve), each with only those fields and only when they
    changed, and the run's active wall seconds at it (``wall_s``: the time between records
    summed, a gap longer than ``MAX_GAP_S`` counted as none, so that a run stopped and resumed
    counts its training only).
    Checkpoints, replay snapshots, logs and TensorBoard files stay behind.
    """
    from fusionrl.core.fileio import atomic_write_text
    from fusionrl.core.summary import SUMMARY_FILE

    src = Path(run)
    if not (src / SUMMARY_FILE).is_file():
        raise FileNotFoundError(f"{src}: no summary.json (not a finished `fusion train` run)")
    dest = Path(dest_root) / src.name
    dest.mkdir(parents=True, exist_ok=True)
    here = f"{Path.cwd().resolve()}/"
    for name in (SUMMARY_FILE, "config.toml"):
        if (src / name).is_file():
            atomic_write_text(dest / name, (src / name).read_text().replace(here, ""))
    lines: list[str] = []
    last: dict[str, tuple[Any, ...]] = {}
    wall_s, prev_t = 0.0, None
    stats = src / "stats.jsonl"
    for line in stats.read_text().splitlines() if stats.is_file() else []:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a crash
        if not isinstance(rec, dict):
            continue
        t = rec.get("time_s")
        if isinstance(t, int | float):
            if prev_t is not None and 0 <= t - prev_t <= MAX_GAP_S:
                wall_s += t - prev_t
            prev_t = t if prev_t is None else max(prev_t, t)
        fields_ = _EXPORTED.get(str(rec.get("role")))
        if not fields_ or fields_[0] not in rec:
            continue
        kept = {
            k: round(v, 6) if isinstance(v, float) else v for k, v in rec.items() if k in fields_
        }
        key = tuple(kept.values())
        if last.get(rec["role"]) == key:
            continue  # the same figures republished each stats period
        last[rec["role"]] = key
        lines.append(json.dumps({"role": rec["role"], **kept, "wall_s": round(wall_s, 1)}))
    atomic_write_text(dest / "scalars.jsonl", "\n".join(lines) + ("\n" if lines else ""))
    return dest
