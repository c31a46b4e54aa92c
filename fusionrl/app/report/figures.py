"""The paper's Figures 3 to 6 and the evaluator's learning curves as PNG, drawn with
matplotlib's Agg canvas, never pyplot's global state."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.app.report.load import Curve, Key, model_rank, order_keys
from fusionrl.evaluation import WITHIN_M, EvalResult

__all__ = [
    "FIGURES",
    "fig3_avg_max_q",
    "fig4_returns",
    "fig5_droppath",
    "fig6_distance_cdf",
    "fig_profiles",
    "fig_training_curves",
]

FIGURES = {
    "fig3": "fig3_avg_max_q.png",
    "curves": "training_curves.png",
    "profiles": "performance_profiles.png",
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
    colours: dict[str, Any] = {}  # one colour and one legend entry per model, whatever its seeds
    for c in curves:
        window = max(1, len(c.values) // 100)
        y = _smooth(c.values, window)
        (line,) = ax.plot(
            c.steps[window - 1 :] if window > 1 and len(c.values) >= window else c.steps,
            y,
            label=c.label if c.label not in colours else "_nolegend_",
            lw=1.2,
            color=colours.get(c.label),
        )
        colours.setdefault(c.label, line.get_color())
    _finish(
        fig,
        ax,
        path,
        xlabel="learner steps (minibatches of 32)",
        ylabel="average max_a Q(s, a) per minibatch",
        title="Fig. 3: average max Q during training",
    )


def seed_band(
    runs: list[dict[str, np.ndarray]], key: str, *, n_boot: int = 1000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(steps, mean over seeds, band low, band high) of ``key`` on the steps every run reached:
    the band is the 95% bootstrap interval of the mean over seeds (None with one seed)."""
    common = runs[0]["step"]
    for r in runs[1:]:
        common = np.intersect1d(common, r["step"])
    values = np.stack([r[key][np.searchsorted(r["step"], common)] for r in runs])
    mean = values.mean(axis=0)
    if len(runs) < 2:
        return common, mean, None, None
    rng = np.random.default_rng(seed)
    draws = values[rng.integers(0, len(runs), (n_boot, len(runs)))].mean(axis=1)
    lo, hi = np.percentile(draws, [2.5, 97.5], axis=0)
    return common, mean, lo, hi


def fig_training_curves(curves: dict[str, list[dict[str, np.ndarray]]], path: Path) -> None:
    """Grips and the share within 10 cm on the evaluator's starts over training: per model the
    mean over its seeds, with the 95% interval of that mean as a band where there are several."""
    fig = _figure(9.0, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    for label in sorted(curves, key=lambda k: model_rank(k)):
        runs = curves[label]
        for ax, key in zip(axes, ("success_rate", "within_10cm"), strict=True):
            steps, mean, lo, hi = seed_band(runs, key)
            n = f"{label} ({len(runs)} seed{'s' if len(runs) > 1 else ''})"
            (line,) = ax.plot(steps, 100 * mean, lw=1.2, marker=".", label=n)
            if lo is not None and hi is not None:
                ax.fill_between(steps, 100 * lo, 100 * hi, color=line.get_color(), alpha=0.2)
    for ax, title in zip(axes, ("grips (success rate)", "within 10 cm"), strict=True):
        ax.set_title(title)
        ax.set_xlabel("learner steps")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("% of the evaluator's starts")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def _boxes(keys: list[Key], evals: dict[Key, EvalResult], path: Path, title: str) -> None:
    if not keys:  # none of the figure's rows among the records: nothing to draw
        return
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
    if not keys:
        return keys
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
        fig,
        ax,
        path,
        xlabel="final distance can to grip spot (m)",
        ylabel="share of roll-outs",
        title="Fig. 6: cumulative distribution of final distances",
    )
    return keys


def fig_profiles(analysis: Any, path: Path, *, points: int = 60) -> list[Key]:
    """Performance profiles (Agarwal et al. 2021, Fig. 5 there): per model, the share of its
    episodes (every seed and start) whose return exceeds tau, against tau, with the 95%
    bootstrap band; all sensors on the left, the robot's lidar alone on the right."""
    keys = order_keys(analysis.scores)
    lo_r = min(float(analysis.scores[k].returns.min()) for k in keys)
    hi_r = max(float(analysis.scores[k].returns.max()) for k in keys)
    taus = np.linspace(lo_r, hi_r, points)

    def profile(x: np.ndarray) -> np.ndarray:
        return np.asarray((x[:, :, None] > taus).mean(axis=1))

    fig = _figure(10.0, 4.0)
    axes = fig.subplots(1, 2, sharey=True)
    drawn = []
    for ax, sensors, title in zip(
        axes, ("all", "robot"), ("all sensors", "the robot's lidar alone"), strict=True
    ):
        # single and random (which see no remote sensor) with all sensors on both panels
        shown = [k for k in keys if k[1] == sensors and k[0] not in ("single", "random")]
        shown += [k for k in keys if k in (("single", "all"), ("random", "all"))]
        for k in shown:
            scores = analysis.scores[k].returns
            point = profile(scores.reshape(1, -1))[0]
            reps = analysis.boot.replicates(k, scores, profile)
            lo, hi = np.percentile(reps, [2.5, 97.5], axis=0)
            style = ":" if k[0] == "random" else "-"
            (line,) = ax.plot(taus, point, ls=style, lw=1.2, label=k[0])
            ax.fill_between(taus, lo, hi, color=line.get_color(), alpha=0.15)
            drawn.append(k)
        ax.set_title(title)
        ax.set_xlabel("return threshold tau")
        ax.grid(alpha=0.3)
        if shown:  # a panel with no rows (no robot-only records) has nothing to name
            ax.legend(fontsize=7)
    axes[0].set_ylabel("share of episodes with return > tau")
    fig.tight_layout()
    fig.savefig(path)
    return drawn
