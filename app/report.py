"""The results report: the paper's Figures 3 to 6 as PNG, a table, and a claim-by-claim check.

Inputs are files, so the report can be rebuilt at any time without rerunning anything:
evaluation records (``fusion eval --out``, one JSON per model and sensor set) and the training
logs under ``runs/`` (TensorBoard event files, or JSONL records with a learner step and
``avg_max_q``). Figures are drawn with matplotlib's Agg canvas, never pyplot's global state.

What each figure is (paper Sec. V):
- Fig. 3, the average max_a Q(s, a) per minibatch over training, one line per run.
- Fig. 4, box plots of the returns of the 100 roll-outs per model (all sensors) and random.
- Fig. 5, late-acc and acc-dp with all sensors and with the robot's alone, beside single, random.
- Fig. 6, the cumulative distribution of the final can-to-grip-spot distance.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from actors.evaluation import WITHIN_M, EvalError, EvalResult
from fusion.config.learner import ARCHITECTURES

__all__ = [
    "MODEL_ORDER",
    "Curve",
    "check_claims",
    "export_run",
    "load_q_curves",
    "load_evals",
    "markdown_table",
    "summary_rows",
    "write_report",
]

# Table I order, then the baseline.
MODEL_ORDER = (*ARCHITECTURES, "random")
FIGURES = {
    "fig3": "fig3_avg_max_q.png",
    "curves": "training_curves.png",
    "fig4": "fig4_returns_box.png",
    "fig5": "fig5_droppath.png",
    "fig6": "fig6_final_distance_cdf.png",
}
_STEP_KEYS = ("learner_steps", "learner/learner_steps", "learner_step", "step")
_Q_KEYS = ("avg_max_q", "learner/avg_max_q")

# The hand-written discussion beside the page: the report links it and never writes it.
DISCUSSION = "results_discussion.md"

Key = tuple[str, str]  # (model, sensors)
DP_ROBOT: Key = ("acc-dp", "robot")
LA_ROBOT: Key = ("late-acc", "robot")


# ----------------------------------------------------------------------------- inputs


def model_label(result: EvalResult, path: Path | None = None) -> str:
    """The row name of an evaluation: its recorded ``model``, else the weights file's stem."""
    if result.meta.get("model"):
        return str(result.meta["model"])
    if result.policy == "random":
        return "random"
    if result.policy:
        return Path(result.policy).stem
    return path.stem.split("__")[0] if path is not None else "policy"


def load_evals(evals_dir: str | Path) -> dict[Key, EvalResult]:
    """Every ``*.json`` evaluation record under ``evals_dir``, keyed by (model, sensors)."""
    out: dict[Key, EvalResult] = {}
    for path in sorted(Path(evals_dir).glob("*.json")):
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise EvalError(f"{path}: not JSON: {exc}") from exc
        if not isinstance(doc, dict) or doc.get("schema") != "fusion.eval/1":
            continue  # not an evaluation record (a summary, a note): not ours to read
        res = EvalResult.from_dict(doc)
        key = (model_label(res, path), res.sensors)
        if key in out:
            raise EvalError(f"{path}: a second evaluation of {key[0]} with sensors {key[1]}")
        out[key] = res
    return out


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

    return sorted(curves, key=lambda c: _curve_rank(c.label))  # Table I order (Fig. 3's legend)


def _curve_rank(label: str) -> tuple[int, str]:
    arch = label.removesuffix(" (refine)")
    return (MODEL_ORDER.index(arch) if arch in MODEL_ORDER else len(MODEL_ORDER), label)


def _run_identity(run: Path) -> tuple[str, str]:
    """(label, mode) of a run folder: its architecture and learner mode as the run's
    ``config.toml`` (written by the supervisor) or ``summary.json`` records them."""
    import tomllib

    docs: list[dict[str, Any]] = []
    with contextlib.suppress(OSError, tomllib.TOMLDecodeError):
        docs.append(tomllib.loads((run / "config.toml").read_text()))
    with contextlib.suppress(OSError, json.JSONDecodeError):
        docs.append(json.loads((run / "summary.json").read_text()))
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
        fields_ = _EXPORTED.get(rec.get("role")) if isinstance(rec, dict) else None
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


def load_eval_curves(runs_dir: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The evaluator's learning curve of every DQN run under ``runs_dir``: per run label,
    ``step``, ``success_rate`` and ``within_10cm`` on the evaluator's own starts."""
    root = Path(runs_dir)
    out: dict[str, dict[str, np.ndarray]] = {}
    for run in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        label, mode = _run_identity(run)
        if mode != "dqn":
            continue
        rows: dict[int, tuple[float, float]] = {}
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
                    rows[int(step)] = (
                        float(rec["evaluator/success_rate"]),
                        float(rec.get("evaluator/within_10cm", np.nan)),
                    )
        if rows:
            steps = np.array(sorted(rows))
            out[label] = {
                "step": steps,
                "success_rate": np.array([rows[k][0] for k in steps]),
                "within_10cm": np.array([rows[k][1] for k in steps]),
            }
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
            doc = json.loads((run / "summary.json").read_text())
        except (OSError, json.JSONDecodeError):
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
            }
        )
    return sorted(rows, key=lambda r: _curve_rank(str(r["model"])))


def runs_table(rows: list[dict[str, Any]]) -> str:
    def num(v: Any, fmt: str) -> str:
        return "-" if not isinstance(v, int | float) else format(v, fmt)

    lines = [
        "| run | model | learner steps | of the paper's budget | env steps | wall (s) "
        "| updates/s | env steps/s | ended by |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['model']} | {r['learner_steps']:,} | "
            f"{100 * r['paper_fraction']:.2f}% | {r['env_steps']:,} | "
            f"{num(r['train_wall_s'], '.0f')} | {num(r['updates_per_s'], '.1f')} | "
            f"{num(r['env_steps_per_s'], '.0f')} | {r['ended_by']} |"
        )
    return "\n".join(lines)


# ----------------------------------------------------------------------------- table and claims


def _order(keys: Iterable[Key]) -> list[Key]:
    sensor_order = ("all", "robot+corner1", "robot+corner2", "robot")

    def rank(k: Key) -> tuple[int, str, int, str]:
        m = MODEL_ORDER.index(k[0]) if k[0] in MODEL_ORDER else len(MODEL_ORDER)
        s = sensor_order.index(k[1]) if k[1] in sensor_order else len(sensor_order)
        return (m, k[0], s, k[1])

    return sorted(keys, key=rank)


def reference_results(evals: dict[Key, EvalResult]) -> dict[str, Any] | None:
    """The references (random, scripted, stand-still) on the starts the records were run on:
    the shipped configurations, when every record's digest says so (None otherwise)."""
    from actors.evaluation import configs_digest, load_configs, references

    configs = load_configs()
    digests = {r.meta.get("configs_sha256") for r in evals.values()}
    if not evals or digests != {configs_digest(configs[: len(next(iter(evals.values())).returns)])}:
        return None
    n = len(next(iter(evals.values())).returns)
    return references(configs[:n])


def summary_rows(
    evals: dict[Key, EvalResult], refs: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """One row per (model, sensors): the figures of ``EvalResult.summary()``, the normalised
    score against the references, then the scripted and stand-still references themselves."""
    from actors.evaluation import normalised_score, quality

    rows = []
    for m, s in _order(evals):
        row: dict[str, Any] = {"model": m, "sensors": s, **evals[(m, s)].summary()}
        if refs is not None:
            row["normalised_score"] = quality(evals[(m, s)], refs)["normalised_score"]
        rows.append(row)
    if refs is not None:
        scripted = refs["scripted"]
        rows.append({"model": "scripted (true poses)", "sensors": "all", **scripted.summary(),
                     "normalised_score": 1.0})  # fmt: skip
        still = refs["stand-still"]
        rows.append({
            "model": "stand-still", "sensors": "-", "episodes": float(len(still)),
            "median_return": float(np.median(still)),
            "iqr_return": float(np.subtract(*np.quantile(still, [0.75, 0.25]))),
            "within_10cm": float(refs.get("stand-still-within", float("nan"))),
            "success_rate": 0.0, "mean_return": float(np.mean(still)),
            "normalised_score": normalised_score(still, refs),
        })  # fmt: skip
    return rows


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


def check_claims(evals: dict[Key, EvalResult]) -> list[dict[str, str]]:
    """The paper's claims (Sec. V-B, V-C), each with a fixed criterion stated up front, the
    verdict on these evaluations and the numbers behind it. Criteria are on median returns
    (the paper compares box plots) and never tuned to the results."""
    med = {k: v.summary()["median_return"] for k, v in evals.items()}
    iqr = {k: v.summary()["iqr_return"] for k, v in evals.items()}

    def m(model: str, sensors: str = "all") -> float | None:
        return med.get((model, sensors))

    claims: list[dict[str, str]] = []

    def add(claim: str, criterion: str, verdict: bool | None, detail: str) -> None:
        text = "not measured" if verdict is None else ("holds" if verdict else "does not hold")
        claims.append({"claim": claim, "criterion": criterion, "verdict": text, "detail": detail})

    fused = ("early-small", "early-large", "late-concat", "late-conv", "late-acc")
    fused_m: dict[str, float] = {a: med[(a, "all")] for a in fused if (a, "all") in med}
    single = m("single")
    add(
        "Fused models beat single (Fig. 4)",
        "every fused model's median return (all sensors) above single's",
        None if single is None or not fused_m else all(v > single for v in fused_m.values()),
        _fmt({"single": single, **fused_m}),
    )
    early = [v for a, v in fused_m.items() if a.startswith("early")]
    late = [v for a, v in fused_m.items() if a.startswith("late")]
    gap = None if single is None or not fused_m else float(np.mean(list(fused_m.values()))) - single
    diff = None if not early or not late else abs(float(np.mean(early)) - float(np.mean(late)))
    add(
        "Early and late fusion are close (Fig. 4)",
        "abs(mean early median - mean late median) below half the fused-minus-single gap",
        None if diff is None or gap is None else diff < abs(gap) / 2,
        _fmt({"abs(early - late)": diff, "fused - single": gap}),
    )
    big = [fused_m[a] for a in ("early-large", "late-concat") if a in fused_m]
    small = [fused_m[a] for a in ("early-small", "late-conv", "late-acc") if a in fused_m]
    add(
        "The bigger models are slightly better (Fig. 4)",
        "mean median of early-large and late-concat above that of the smaller fused models",
        None if not big or not small else float(np.mean(big)) > float(np.mean(small)),
        _fmt({"big": _mean(big), "small": _mean(small)}),
    )
    la_r, rnd = m("late-acc", "robot"), m("random")
    add(
        "late-acc with the robot's sensor alone does worse than random (Fig. 5)",
        "median return of late-acc (robot) below random's",
        None if la_r is None or rnd is None else la_r < rnd,
        _fmt({"late-acc robot": la_r, "random": rnd}),
    )
    dp_r, dp_a, la_a = m("acc-dp", "robot"), m("acc-dp"), m("late-acc")
    single_iqr = iqr.get(("single", "all"))
    add(
        "acc-dp with the robot's sensor alone is on par with single (Fig. 5)",
        "medians differ by at most a quarter of single's IQR",
        None
        if dp_r is None or single is None or single_iqr is None
        else abs(dp_r - single) <= 0.25 * single_iqr,
        _fmt({"acc-dp robot": dp_r, "single": single, "single IQR": single_iqr}),
    )
    la_iqr = iqr.get(("late-acc", "all"))
    add(
        "acc-dp with all sensors is close to late-acc (Fig. 5)",
        "medians differ by at most a quarter of late-acc's IQR",
        None
        if dp_a is None or la_a is None or la_iqr is None
        else abs(dp_a - la_a) <= 0.25 * la_iqr,
        _fmt({"acc-dp": dp_a, "late-acc": la_a, "late-acc IQR": la_iqr}),
    )
    within = {
        f"{k[0]} ({k[1]})": v.summary()["within_10cm"]
        for k, v in evals.items()
        if k[0] != "random" and k[1] == "all"
    }
    add(
        f"More than half of the episodes end within {WITHIN_M * 100:.0f} cm (Fig. 6)",
        "every trained model (all sensors): share within 10 cm above 0.5",
        None if not within else all(v > 0.5 for v in within.values()),
        _fmt(within),
    )
    return claims


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def _fmt(values: Mapping[str, float | None]) -> str:
    return ", ".join(f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in values.items())


# ----------------------------------------------------------------------------- figures


def _figure(width: float = 7.0, height: float = 4.0) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(values) < window:
        return values
    kernel = np.ones(window) / window
    return np.convolve(values, kernel, mode="valid")


def fig3_avg_max_q(curves: list[Curve], path: Path) -> None:
    fig = _figure()
    ax = fig.add_subplot()
    for c in curves:
        window = max(1, len(c.values) // 100)
        y = _smooth(c.values, window)
        ax.plot(
            c.steps[window - 1 :] if window > 1 and len(c.values) >= window else c.steps,
            y,
            label=c.label,
            lw=1.2,
        )
    ax.set_xlabel("learner steps (minibatches of 32)")
    ax.set_ylabel("average max_a Q(s, a) per minibatch")
    ax.set_title("Fig. 3: average max Q during training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def fig_training_curves(curves: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Grips and the share within 10 cm on the evaluator's starts over training, per run."""
    fig = _figure(9.0, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    for label in sorted(curves, key=lambda k: _curve_rank(k)):
        c = curves[label]
        for ax, key in zip(axes, ("success_rate", "within_10cm"), strict=True):
            ax.plot(c["step"], 100 * c[key], lw=1.2, marker=".", label=label)
    for ax, title in zip(axes, ("grips (success rate)", "within 10 cm"), strict=True):
        ax.set_title(title)
        ax.set_xlabel("learner steps")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("% of the evaluator's starts")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def _boxes(keys: list[Key], evals: dict[Key, EvalResult], path: Path, title: str) -> None:
    fig = _figure(max(5.0, 1.0 + 0.9 * len(keys)), 4.2)
    ax = fig.add_subplot()
    labels = [m if s == "all" or m == "random" else f"{m}\n({s})" for m, s in keys]
    ax.boxplot([evals[k].returns for k in keys], tick_labels=labels, whis=1.5)
    ax.set_ylabel("return per roll-out")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    fig.savefig(path)


def fig4_returns(evals: dict[Key, EvalResult], path: Path) -> list[Key]:
    keys = [k for k in _order(evals) if k[1] == "all" or k[0] == "random"]
    keys = [k for k in keys if k[0] != "random"] + [k for k in keys if k[0] == "random"][:1]
    _boxes(keys, evals, path, "Fig. 4: returns of the roll-outs per model")
    return keys


def fig5_droppath(evals: dict[Key, EvalResult], path: Path) -> list[Key]:
    wanted = [
        ("late-acc", "all"),
        ("late-acc", "robot"),
        ("acc-dp", "all"),
        ("acc-dp", "robot"),
        ("single", "all"),
    ]
    keys = [k for k in wanted if k in evals] + [k for k in _order(evals) if k[0] == "random"][:1]
    _boxes(keys, evals, path, "Fig. 5: DropPath, all sensors vs the robot's alone")
    return keys


def fig6_distance_cdf(evals: dict[Key, EvalResult], path: Path) -> list[Key]:
    # All sensors for every model; the robot's alone for the two of Fig. 5 (single has no
    # remote sensors, so its robot-only curve would repeat its own).
    keys = [k for k in _order(evals) if k[1] == "all" or k in (DP_ROBOT, LA_ROBOT)]
    keys = [k for k in keys if k[0] != "random"] + [k for k in keys if k[0] == "random"][:1]
    fig = _figure()
    ax = fig.add_subplot()
    for k in keys:
        d = np.sort(evals[k].final_distances)
        y = np.arange(1, len(d) + 1) / len(d)
        style = "--" if k[1] == "robot" else (":" if k[0] == "random" else "-")
        label = k[0] if k[1] == "all" or k[0] == "random" else f"{k[0]} ({k[1]})"
        ax.step(d, y, where="post", ls=style, label=label, lw=1.2)
    ax.axvline(WITHIN_M, color="grey", lw=0.8)
    ax.set_xlabel("final distance can to grip spot (m)")
    ax.set_ylabel("share of roll-outs")
    ax.set_title("Fig. 6: cumulative distribution of final distances")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return keys


# ----------------------------------------------------------------------------- the page


def write_report(
    evals_dir: str | Path,
    runs_dir: str | Path | None,
    out_dir: str | Path,
    *,
    name: str = "results.md",
) -> dict[str, Any]:
    """Draw the figures under ``out_dir/figures/`` and write ``out_dir/name`` (markdown) and
    ``out_dir/results_summary.json``; returns what was written."""
    out = Path(out_dir)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    evals = load_evals(evals_dir)
    # Fig. 3 is the DQN phase (Eq. 2); a refine run's curve restarts at step 0 on another loss.
    curves = [
        c for c in (load_q_curves(runs_dir) if runs_dir is not None else []) if c.mode == "dqn"
    ]
    written: dict[str, str] = {}
    if curves:
        fig3_avg_max_q(curves, figdir / FIGURES["fig3"])
        written["fig3"] = str(figdir / FIGURES["fig3"])
    if runs_dir is not None and (eval_curves := load_eval_curves(runs_dir)):
        fig_training_curves(eval_curves, figdir / FIGURES["curves"])
        written["curves"] = str(figdir / FIGURES["curves"])
    if evals:
        for fig, fn in (
            ("fig4", fig4_returns),
            ("fig5", fig5_droppath),
            ("fig6", fig6_distance_cdf),
        ):
            fn(evals, figdir / FIGURES[fig])
            written[fig] = str(figdir / FIGURES[fig])
    rows = summary_rows(evals, reference_results(evals))
    claims = check_claims(evals)
    runs = load_runs(runs_dir)
    discussion = out / DISCUSSION if (out / DISCUSSION).is_file() else None
    page = _page(rows, claims, evals, curves, written, runs, discussion)
    (out / name).write_text(page)
    summary = {
        "rows": rows,
        "claims": claims,
        "figures": written,
        "curves": [c.label for c in curves],
        "runs": runs,
    }
    (out / "results_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return {"markdown": str(out / name), **summary}


def _cell(text: str) -> str:
    return text.replace("|", "\\|")  # a bare pipe would split a markdown table cell


def _page(
    rows: list[dict[str, Any]],
    claims: list[dict[str, str]],
    evals: dict[Key, EvalResult],
    curves: list[Curve],
    written: dict[str, str],
    runs: list[dict[str, Any]],
    discussion: Path | None = None,
) -> str:
    parts = [
        "# Results (generated by `fusion report`)",
        "",
        "Greedy roll-outs from the fixed start configurations of `actors/data/eval_configs.json`"
        " (paper Sec. V-B); rebuilt from the evaluation records and training logs, so rerunning"
        " `fusion report` overwrites this page. Beside the models, on the same starts: the"
        " scripted controller (it reads the true poses: what the task allows) and standing still"
        " (the start's reward every step). The normalised score is, per start, (return - random)"
        " / (scripted - random), median over the starts: 0 is random actions, 1 the scripted"
        " controller.",
        "",
        *(
            [
                f"What these numbers mean, how they compare with the paper and what is doubtful:"
                f" [{discussion.name}]({discussion.name}) (hand-written, not regenerated).",
                "",
            ]
            if discussion is not None
            else []
        ),
        "## Table",
        "",
        markdown_table(rows) if rows else "_No evaluation records found._",
        "",
        "## The paper's claims, checked",
        "",
        "| claim | criterion | verdict | measured |",
        "| --- | --- | --- | --- |",
    ]
    parts += [
        f"| {_cell(c['claim'])} | {_cell(c['criterion'])} | **{c['verdict']}** "
        f"| {_cell(c['detail'])} |"
        for c in claims
    ]
    parts += ["", "## Training runs", ""]
    parts += [runs_table(runs) if runs else "_No run summaries found._"]
    parts += ["", "## Figures", ""]
    captions = {
        "fig3": "Fig. 3: average max Q per minibatch during training"
        + (f" ({', '.join(c.label for c in curves)})" if curves else ""),
        "curves": "Learning curves: grips and share within 10 cm on the evaluator's starts "
        "(not the table's) during training",
        "fig4": "Fig. 4: box plots of the returns per model (all sensors) and random",
        "fig5": "Fig. 5: late-acc and acc-dp, all sensors and robot only, beside single and random",
        "fig6": "Fig. 6: cumulative distribution of the final distance can to grip spot",
    }
    for fig in FIGURES:
        if fig in written:
            parts += [f"![{captions[fig]}](figures/{FIGURES[fig]})", "", f"*{captions[fig]}*", ""]
        else:
            parts += [f"*{captions[fig]}: no data.*", ""]
    parts += ["## Reproduce a row", "", "```sh"]
    for m, s in _order(evals):
        res = evals[(m, s)]
        cmd = res.meta.get("command") or (
            f"fusion eval {res.policy or m} --sensors {s} --episodes {len(res.returns)}"
        )
        parts.append(cmd)
    parts += ["```", ""]
    return "\n".join(parts)
