"""The report's inputs, read from files: evaluation records (``fusion eval --out``), the
average max Q and the evaluator's curve of each training run, and each run's summary; and the
order every table and figure lists models in (Table I's, then the baseline).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.core.config.learner import ARCHITECTURES
from fusionrl.core.spec import SENSOR_SETS
from fusionrl.core.summary import SUMMARY_FILE, read_summary
from fusionrl.evaluation import EvalError, EvalResult

__all__ = [
    "MODEL_ORDER",
    "PAPER_UPDATES",
    "Curve",
    "Key",
    "load_eval_curves",
    "load_eval_seeds",
    "load_evals",
    "load_seed_curves",
    "pool_seeds",
    "load_q_curves",
    "load_runs",
    "model_label",
    "model_rank",
    "order_keys",
]

# Table I order, then the baseline.
MODEL_ORDER = (*ARCHITECTURES, "random")
_STEP_KEYS = ("learner_steps", "learner/learner_steps", "learner_step", "step")
_Q_KEYS = ("avg_max_q", "learner/avg_max_q")

Key = tuple[str, str]  # (model, sensors)
Seed = int | None  # the training run's seed (``train_seed`` of a sweep's record); None: unknown


def model_label(result: EvalResult, path: Path | None = None) -> str:
    """The row name of an evaluation: its recorded ``model``, else the weights file's stem."""
    if result.meta.get("model"):
        return str(result.meta["model"])
    if result.policy == "random":
        return "random"
    if result.policy:
        return Path(result.policy).stem
    return path.stem.split("__")[0] if path is not None else "policy"


def load_eval_seeds(evals_dir: str | Path) -> dict[Key, dict[Seed, EvalResult]]:
    """Every ``*.json`` evaluation record under ``evals_dir``, keyed by (model, sensors) and
    then by the seed of the training run it evaluates (the record's ``train_seed``, which
    ``fusion sweep`` writes; None where a record has none, as the single-seed results do)."""
    out: dict[Key, dict[Seed, EvalResult]] = {}
    for path in sorted(Path(evals_dir).glob("*.json")):
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise EvalError(f"{path}: not JSON: {exc}") from exc
        if not isinstance(doc, dict) or doc.get("schema") != "fusion.eval/1":
            continue  # not an evaluation record (a summary, a note): not ours to read
        res = EvalResult.from_dict(doc)
        key = (model_label(res, path), res.sensors)
        seed = res.meta.get("train_seed")
        seed = int(seed) if isinstance(seed, int) else None
        seeds = out.setdefault(key, {})
        if seed in seeds:
            raise EvalError(
                f"{path}: a second evaluation of {key[0]} with sensors {key[1]}"
                + (f" and training seed {seed}" if seed is not None else "")
            )
        seeds[seed] = res
    return out


def pool_seeds(seeds: dict[Seed, EvalResult]) -> EvalResult:
    """One record of every seed's episodes, seed after seed (ascending; an unknown seed first):
    what the point table and the figures of several seeds show. The meta is the first's."""
    order = sorted(seeds, key=lambda s: -1 if s is None else s)
    first = seeds[order[0]]
    if len(order) == 1:
        return first
    parts = [seeds[s] for s in order]
    return EvalResult(
        returns=np.concatenate([p.returns for p in parts]),
        successes=np.concatenate([p.successes for p in parts]),
        final_distances=np.concatenate([p.final_distances for p in parts]),
        lengths=np.concatenate([p.lengths for p in parts]),
        sensors=first.sensors,
        policy=first.policy,
        meta={**first.meta, "train_seeds": order},
    )


def load_evals(evals_dir: str | Path) -> dict[Key, EvalResult]:
    """Every evaluation record under ``evals_dir``, keyed by (model, sensors); the records of
    several training seeds of one key pooled (:func:`pool_seeds`)."""
    return {k: pool_seeds(v) for k, v in load_eval_seeds(evals_dir).items()}


@dataclass
class Curve:
    """One training run's average max Q per minibatch against the learner step."""

    label: str
    steps: np.ndarray
    values: np.ndarray
    mode: str = "dqn"  # dqn (Eq. 2, what Fig. 3 shows) or refine (Eq. 3)


def load_q_curves(runs_dir: str | Path) -> list[Curve]:
    """Fig. 3's data: one curve per run folder under ``runs_dir`` that logged ``avg_max_q``.

    The label is the run's architecture where its ``summary.json`` (or ``config.json``) says it,
    else the folder's name. TensorBoard event files win over JSONL where a run has both.
    """
    root = Path(runs_dir)
    if not root.is_dir():
        return []
    curves = []
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        steps, values = _tensorboard_curve(run)
        if len(steps) == 0:
            steps, values = _jsonl_curve(run)
        if len(steps):
            order = np.argsort(steps, kind="stable")
            label, mode = _run_identity(run)
            curves.append(Curve(label, steps[order], values[order], mode))

    return sorted(curves, key=lambda c: model_rank(c.label))  # Table I order (Fig. 3's legend)


def model_rank(label: str) -> tuple[int, str]:
    """Where a run's label sorts: by its architecture in Table I, then by name."""
    arch = label.removesuffix(" (refine)")
    return (MODEL_ORDER.index(arch) if arch in MODEL_ORDER else len(MODEL_ORDER), label)


def _run_identity(run: Path) -> tuple[str, str]:
    """(label, mode) of a run folder: its architecture and learner mode as the run's
    ``config.toml`` (written by the supervisor) or ``summary.json`` records them."""
    import tomllib

    docs: list[dict[str, Any]] = []
    with contextlib.suppress(OSError, tomllib.TOMLDecodeError):
        docs.append(tomllib.loads((run / "config.toml").read_text()))
    with contextlib.suppress(OSError, ValueError):
        docs.append(dict(read_summary(run / SUMMARY_FILE)))
    for doc in docs:
        if not isinstance(doc, dict):
            continue
        learner = doc.get("learner") or doc.get("settings", {}).get("learner") or {}
        arch = doc.get("architecture") or learner.get("architecture")
        mode = str(doc.get("mode") or learner.get("mode") or "dqn")
        if arch:
            return (f"{arch} (refine)" if mode == "refine" else str(arch)), mode
    return run.name, "dqn"


def _tensorboard_curve(run: Path) -> tuple[np.ndarray, np.ndarray]:
    files = sorted(run.rglob("events.out.tfevents.*"))
    if not files:
        return np.zeros(0), np.zeros(0)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    steps: list[float] = []
    values: list[float] = []
    for folder in sorted({f.parent for f in files}):
        acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
        acc.Reload()
        # "learner/avg_max_q" (the online net's), not "learner/teacher_avg_max_q" of a refine run
        tags = [t for t in acc.Tags().get("scalars", []) if t.split("/")[-1] == "avg_max_q"]
        for tag in tags[:1]:
            for event in acc.Scalars(tag):
                steps.append(event.step)
                values.append(event.value)
    return np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64)


def _jsonl_curve(run: Path) -> tuple[np.ndarray, np.ndarray]:
    steps: list[float] = []
    values: list[float] = []
    for path in sorted(run.rglob("*.jsonl")):
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a crash: the rest of the file still counts
            if not isinstance(rec, dict):
                continue
            step = next((rec[k] for k in _STEP_KEYS if k in rec), None)
            q = next((rec[k] for k in _Q_KEYS if k in rec), None)
            if isinstance(step, int | float) and isinstance(q, int | float):
                steps.append(float(step))
                values.append(float(q))
    return np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64)


def _run_eval_curve(run: Path) -> dict[str, np.ndarray] | None:
    """``step``, ``success_rate``, ``within_10cm`` and ``wall_s`` (the run's active seconds) of
    a run's evaluator records (None: none)."""
    rows: dict[int, tuple[float, float, float]] = {}
    for path in sorted(run.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(rec, dict) or "evaluator/success_rate" not in rec:
                continue
            step = rec.get("evaluator/learner_step")
            if isinstance(step, int | float):
                wall = rec.get("wall_s")
                rows[int(step)] = (
                    float(rec["evaluator/success_rate"]),
                    float(rec.get("evaluator/within_10cm", np.nan)),
                    float(wall) if isinstance(wall, int | float) else np.nan,
                )
    if not rows:
        return None
    steps = np.array(sorted(rows))
    return {
        "step": steps,
        "success_rate": np.array([rows[k][0] for k in steps]),
        "within_10cm": np.array([rows[k][1] for k in steps]),
        "wall_s": np.array([rows[k][2] for k in steps]),  # NaN: exported before it was kept
    }


def _run_dirs(runs_dir: str | Path) -> list[Path]:
    root = Path(runs_dir)
    return sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []


def load_eval_curves(runs_dir: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The evaluator's learning curve of every DQN run under ``runs_dir``: per run label,
    ``step``, ``success_rate`` and ``within_10cm`` on the evaluator's own starts (the last run
    of a label where several seeds share it: :func:`load_seed_curves` keeps them all)."""
    return {label: runs[-1] for label, runs in load_seed_curves(runs_dir).items()}


def load_seed_curves(runs_dir: str | Path) -> dict[str, list[dict[str, np.ndarray]]]:
    """Per model label, the evaluator's learning curve of each DQN run of it (one per seed),
    in the order of the run folders' names."""
    out: dict[str, list[dict[str, np.ndarray]]] = {}
    for run in _run_dirs(runs_dir):
        label, mode = _run_identity(run)
        if mode == "dqn" and (curve := _run_eval_curve(run)) is not None:
            out.setdefault(label, []).append(curve)
    return out


# The paper's budgets (Sec. V): 1.5M minibatches of DQN training, 1M of refinement.
PAPER_UPDATES = {"dqn": 1_500_000, "refine": 1_000_000}


def load_runs(runs_dir: str | Path | None) -> list[dict[str, Any]]:
    """One row per run folder with a ``summary.json`` (written by `fusion train` / `refine`):
    what the run actually did, and that as a share of the paper's budget."""
    root = Path(runs_dir) if runs_dir is not None else None
    if root is None or not root.is_dir():
        return []
    rows = []
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        try:
            doc: dict[str, Any] = dict(read_summary(run / SUMMARY_FILE))
        except (OSError, ValueError):
            continue
        label, mode = _run_identity(run)
        steps = int(doc.get("learner_steps") or 0)
        rows.append(
            {
                "run": run.name,
                "model": label,
                "mode": mode,
                "learner_steps": steps,
                "paper_fraction": steps / PAPER_UPDATES.get(mode, PAPER_UPDATES["dqn"]),
                "env_steps": int(doc.get("env_steps") or 0),
                "train_wall_s": doc.get("train_wall_s"),
                "updates_per_s": doc.get("updates_per_s"),
                "env_steps_per_s": doc.get("env_steps_per_s"),
                "ended_by": doc.get("ended_by"),
                "seed": doc.get("seed"),
            }
        )
    return sorted(rows, key=lambda r: model_rank(str(r["model"])))


def order_keys(keys: Iterable[Key]) -> list[Key]:
    """(model, sensors) keys in Table I's order of models, all sensors before fewer."""
    sensor_order = tuple(SENSOR_SETS)

    def rank(k: Key) -> tuple[int, str, int, str]:
        m = MODEL_ORDER.index(k[0]) if k[0] in MODEL_ORDER else len(MODEL_ORDER)
        s = sensor_order.index(k[1]) if k[1] in sensor_order else len(sensor_order)
        return (m, k[0], s, k[1])

    return sorted(keys, key=rank)
