"""The paper's Figures 3 to 6 and the evaluator's learning curves as PNG, drawn with
matplotlib's Agg canvas, never pyplot's global state."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from actors.evaluation import WITHIN_M, EvalResult
from app.report.load import Curve, Key, model_rank, order_keys

__all__ = [
    "FIGURES",
    "fig3_avg_max_q",
    "fig4_returns",
    "fig5_droppath",
    "fig6_distance_cdf",
    "fig_training_curves",
]

FIGURES = {
    "fig3": "fig3_avg_max_q.png",
    "curves": "training_curves.png",
    "fig4": "fig4_returns_box.png",
    "fig5": "fig5_droppath.png",
    "fig6": "fig6_final_distance_cdf.png",
}
DP_ROBOT: Key = ("acc-dp", "robot")
LA_ROBOT: Key = ("late-acc", "robot")


def _figure(width: float = 7.0, height: float = 4.0) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _finish(fig: Any, ax: Any, path: Path, *, xlabel: str, ylabel: str, title: str) -> None:
    """Label one-axes figure, grid and legend it, and save it to ``path``."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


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
    _finish(
        fig, ax, path,
        xlabel="learner steps (minibatches of 32)",
        ylabel="average max_a Q(s, a) per minibatch",
        title="Fig. 3: average max Q during training",
    )  # fmt: skip


def fig_training_curves(curves: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Grips and the share within 10 cm on the evaluator's starts over training, per run."""
    fig = _figure(9.0, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    for label in sorted(curves, key=lambda k: model_rank(k)):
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
    keys = [k for k in order_keys(evals) if k[1] == "all" or k[0] == "random"]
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
    keys = [k for k in wanted if k in evals] + [k for k in order_keys(evals) if k[0] == "random"][
        :1
    ]
    _boxes(keys, evals, path, "Fig. 5: DropPath, all sensors vs the robot's alone")
    return keys


def fig6_distance_cdf(evals: dict[Key, EvalResult], path: Path) -> list[Key]:
    # All sensors for every model; the robot's alone for the two of Fig. 5 (single has no
    # remote sensors, so its robot-only curve would repeat its own).
    keys = [k for k in order_keys(evals) if k[1] == "all" or k in (DP_ROBOT, LA_ROBOT)]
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
    _finish(
        fig, ax, path,
        xlabel="final distance can to grip spot (m)",
        ylabel="share of roll-outs",
        title="Fig. 6: cumulative distribution of final distances",
    )  # fmt: skip
    return keys
