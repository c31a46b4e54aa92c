"""The report's tables: one row per (model, sensors) beside the references, and one per
training run."""

from __future__ import annotations

from typing import Any

import numpy as np

from fusionrl.app.report.load import Key, model_rank, order_keys
from fusionrl.evaluation import EvalResult

__all__ = [
    "QUALITY_BARS",
    "markdown_table",
    "reference_results",
    "runs_table",
    "summary_rows",
    "time_to_quality_rows",
    "time_to_quality_table",
]

# The grip rates of the time to quality, on the evaluator's own starts.
QUALITY_BARS = (0.5, 0.8)


def reference_results(
    evals: dict[Key, EvalResult], configs: np.ndarray | None = None
) -> dict[str, Any] | None:
    """The references (random, scripted, stand-still) on the starts the records were run on:
    ``configs`` (default: the shipped configurations), when every record's digest says the
    records ran on their first n (None otherwise)."""
    from fusionrl.evaluation import configs_digest, load_configs, references

    if not evals:
        return None
    configs = load_configs() if configs is None else configs
    digests = {r.meta.get("configs_sha256") for r in evals.values()}
    first = next(iter(evals.values()))
    # a record pooled over seeds holds several times its starts: its meta says how many
    n = int(first.meta.get("episodes") or len(first.returns))
    if n > len(configs) or digests != {configs_digest(configs[:n])}:
        return None
    return references(configs[:n])


def summary_rows(
    evals: dict[Key, EvalResult], refs: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """One row per (model, sensors): the figures of ``EvalResult.summary()``, the normalised
    score against the references, then the scripted and stand-still references themselves."""
    from fusionrl.evaluation import normalised_score

    rows = []
    for m, s in order_keys(evals):
        row: dict[str, Any] = {"model": m, "sensors": s, **evals[(m, s)].summary()}
        if refs is not None:
            row["normalised_score"] = normalised_score(
                evals[(m, s)].returns, _tiled(refs, len(evals[(m, s)].returns))
            )
        rows.append(row)
    if refs is not None:
        scripted = refs["scripted"]
        rows.append(
            {
                "model": "scripted (true poses)",
                "sensors": "all",
                **scripted.summary(),
                "normalised_score": 1.0,
            }
        )
        still = refs["stand-still"]
        rows.append(
            {
                "model": "stand-still",
                "sensors": "-",
                "episodes": float(len(still)),
                "median_return": float(np.median(still)),
                "iqr_return": float(np.subtract(*np.quantile(still, [0.75, 0.25]))),
                "within_10cm": float(refs.get("stand-still-within", float("nan"))),
                "success_rate": 0.0,
                "mean_return": float(np.mean(still)),
                "normalised_score": normalised_score(still, refs),
            }
        )
    return rows


def _tiled(refs: dict[str, Any], n: int) -> dict[str, Any]:
    """The references repeated to ``n`` episodes: a record pooled over seeds holds its starts
    once per seed, in the same order."""
    reps = n // len(refs["random"].returns)
    if reps <= 1:
        return refs
    return {
        name: EvalResult(
            returns=np.tile(refs[name].returns, reps),
            successes=np.tile(refs[name].successes, reps),
            final_distances=np.tile(refs[name].final_distances, reps),
            lengths=np.tile(refs[name].lengths, reps),
        )
        for name in ("random", "scripted")
    }


def markdown_table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| model | sensors | episodes | median return | IQR | within 10 cm | success rate "
        "| mean return | normalised score |\n"
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    lines = [head]
    for r in rows:
        score = r.get("normalised_score")
        lines.append(
            f"| {r['model']} | {r['sensors']} | {int(r['episodes'])} | {r['median_return']:.2f} "
            f"| {r['iqr_return']:.2f} | {100 * r['within_10cm']:.0f}% "
            f"| {100 * r['success_rate']:.0f}% | {r['mean_return']:.2f} "
            f"| {'' if score is None else f'{score:.2f}'} |"
        )
    return "\n".join(lines)


def runs_table(rows: list[dict[str, Any]]) -> str:
    def num(v: Any, fmt: str) -> str:
        return "-" if not isinstance(v, int | float) else format(v, fmt)

    lines = [
        "| run | model | learner steps | of the paper's budget | env steps | wall (s) "
        "| updates/s | env steps/s | ended by | seed |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['model']} | {r['learner_steps']:,} | "
            f"{100 * r['paper_fraction']:.2f}% | {r['env_steps']:,} | "
            f"{num(r['train_wall_s'], '.0f')} | {num(r['updates_per_s'], '.1f')} | "
            f"{num(r['env_steps_per_s'], '.0f')} | {r['ended_by']} "
            f"| {'-' if r.get('seed') is None else r['seed']} |"
        )
    return "\n".join(lines)


def time_to_quality_rows(
    curves: dict[str, list[dict[str, np.ndarray]]], bars: tuple[float, ...] = QUALITY_BARS
) -> list[dict[str, Any]]:
    """Per model, for each grip rate in ``bars``: how many of its runs (seeds) reached it on
    the evaluator's starts, and the median (and range) of the learner steps and of the active
    wall seconds at the first evaluation that did. A run exported before ``wall_s`` was kept
    counts by steps only."""
    out = []
    for label in sorted(curves, key=model_rank):
        runs = curves[label]
        row: dict[str, Any] = {"model": label, "runs": len(runs)}
        for bar in bars:
            steps, walls = [], []
            for c in runs:
                hit = np.flatnonzero(np.asarray(c["success_rate"]) >= bar)
                if hit.size:
                    steps.append(float(c["step"][hit[0]]))
                    wall = float(np.asarray(c.get("wall_s", [np.nan] * len(c["step"])))[hit[0]])
                    if np.isfinite(wall):
                        walls.append(wall)
            key = f"{round(100 * bar)}"
            row[f"reached_{key}"] = len(steps)
            row[f"steps_{key}"] = _spread(steps)
            row[f"wall_s_{key}"] = _spread(walls)
        out.append(row)
    return out


def _spread(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values)
    return {
        "median": float(np.median(v)),
        "min": float(v.min()),
        "max": float(v.max()),
        "n": int(v.size),
    }


def time_to_quality_table(
    rows: list[dict[str, Any]], bars: tuple[float, ...] = QUALITY_BARS
) -> str:
    """:func:`time_to_quality_rows` as markdown: per bar, runs that reached it, then the median
    [range] of minutes (active wall time) and of thousands of updates."""

    def cell(row: dict[str, Any], key: str) -> str:
        n, total = row[f"reached_{key}"], row["runs"]
        if not n:
            return f"0 of {total}"
        wall, steps = row[f"wall_s_{key}"], row[f"steps_{key}"]
        text = f"{n} of {total}: "
        if wall is not None:
            text += (
                f"{wall['median'] / 60:.1f} min [{wall['min'] / 60:.1f}, {wall['max'] / 60:.1f}], "
            )
        return text + (
            f"{steps['median'] / 1000:.0f}k updates [{steps['min'] / 1000:.0f}k, "
            f"{steps['max'] / 1000:.0f}k]"
        )

    keys = [f"{round(100 * b)}" for b in bars]
    head = "| model | " + " | ".join(f"to {k}% grips" for k in keys) + " |"
    lines = [head, "| --- |" + " --- |" * len(keys)]
    for r in rows:
        lines.append(f"| {r['model']} | " + " | ".join(cell(r, k) for k in keys) + " |")
    return "\n".join(lines)
