"""The end of a local run: the delivered weights stamped with their action rule, the evaluation
against random, ``summary.json`` and the plot.

The run's policy ships with ``cluster.action_rule`` (greedy by default, the paper's argmax):
:func:`finish_run` records it in the delivered weights (``best.safetensors`` and
``policy.safetensors``: the ``action_rule`` metadata of ``fusionrl.models.weights``), so that
``fusion eval``, ``fusion export`` and the robot side act under it by default, and judges the
headline under it. The evaluation (Sec. V) runs the trained policy under that rule and a uniform
random policy on the same fixed start configurations (``fusionrl.evaluation.load_configs``), so the
two mean returns are comparable; beside it, the same weights under the other rule. The plot shows
the learner's average max_a Q per minibatch (the paper's Fig. 3) and its loss over learner steps,
from the stats the supervisor recorded, and both policies' returns.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.app.supervisor import RunResult
from fusionrl.core.config import Settings
from fusionrl.core.summary import SUMMARY_FILE, RunSummary, run_summary, write_summary

__all__ = ["cpu_shares", "finish_run", "learner_series", "rates", "write_plot"]


def _records(stats_path: Path) -> Iterator[Any]:
    """Every stats record of ``stats.jsonl`` (none if it is missing; unreadable lines skipped)."""
    if not stats_path.is_file():
        return
    for line in stats_path.read_text().splitlines():
        try:
            yield json.loads(line)
        except ValueError:
            continue


def evaluator_series(stats_path: Path) -> dict[str, list[float]]:
    """The learning curve: the evaluator's records (learner step, grips, within 10 cm, ...)."""
    out: dict[str, list[float]] = {
        k: []
        for k in (
            "learner_step",
            "success_rate",
            "within_10cm",
            "median_return",
            "normalised_score",
        )
    }
    seen: set[int] = set()
    for rec in _records(stats_path):
        step = rec.get("evaluator/learner_step")
        if rec.get("role") != "evaluator" or step is None or step in seen:
            continue
        seen.add(step)
        for k in out:
            out[k].append(float(rec[f"evaluator/{k}"]))
    return out


def learner_series(stats_path: Path) -> dict[str, list[float]]:
    """``time_s``, ``learner_steps``, ``loss``, ``avg_max_q`` of every learner record."""
    out: dict[str, list[float]] = {"time_s": [], "learner_steps": [], "loss": [], "avg_max_q": []}
    for rec in _records(stats_path):
        if rec.get("role") != "learner":
            continue
        values = [
            rec.get(k)
            for k in ("time_s", "learner/learner_steps", "learner/loss", "learner/avg_max_q")
        ]
        if all(isinstance(v, int | float) for v in values):
            for name, v in zip(out, values, strict=True):
                out[name].append(float(v))
    return out


def rates(stats_path: Path, *, learner_steps: int, env_steps: int) -> dict[str, float | None]:
    """Updates/s over the time the learner was learning and env steps/s over the time actors
    acted (first to last record with a non-zero counter): start-up and evaluation excluded."""
    spans: dict[str, list[float]] = {"learner": [], "actor": []}
    counter = {"learner": "learner/learner_steps", "actor": "actor/env_steps"}
    for rec in _records(stats_path):
        role = rec.get("role")
        if role in spans and (rec.get(counter[role]) or 0) > 0 and "time_s" in rec:
            spans[role].append(float(rec["time_s"]))

    def per_s(count: int, times: list[float]) -> float | None:
        span = max(times) - min(times) if len(times) > 1 else 0.0
        return round(count / span, 2) if span > 0 else None

    return {
        "updates_per_s": per_s(learner_steps, spans["learner"]),
        "env_steps_per_s": per_s(env_steps, spans["actor"]),
    }


def cpu_shares(cpu_s: dict[str, float], host: dict[str, float] | None) -> dict[str, Any]:
    """Where a run's CPU went: seconds by role (``actor-0``, ``actor-1`` ... summed as ``actor``)
    and, where the machine's figures are known, each role's share of the machine's capacity
    over the run (cores x wall) beside what other processes took and what stayed idle."""
    by_role: dict[str, float] = {}
    for name, used in cpu_s.items():
        role = name.rsplit("-", 1)[0] if name.rsplit("-", 1)[-1].isdigit() else name
        by_role[role] = round(by_role.get(role, 0.0) + used, 2)
    run_s = round(sum(by_role.values()), 2)
    out: dict[str, Any] = {"by_role_s": by_role, "run_s": run_s}
    if host and host.get("capacity_s"):
        cap, busy = host["capacity_s"], host["busy_s"]
        out |= {
            "host_busy_s": busy,
            "host_capacity_s": cap,
            "share": {
                **{role: round(v / cap, 3) for role, v in by_role.items()},
                "other processes": round(max(0.0, busy - run_s) / cap, 3),
                "idle": round(max(0.0, cap - busy) / cap, 3),
            },
        }
    return out


def _cpu_line(cpu: dict[str, Any]) -> str | None:
    share = cpu.get("share")
    if not share:
        return None
    parts = ", ".join(
        f"{k} {100 * v:.0f}%" for k, v in sorted(share.items(), key=lambda kv: -kv[1])
    )
    return f"the machine's CPU over training ({cpu['host_capacity_s']:.0f} core-s): {parts}"


def _evaluate(settings: Settings, policy_path: Path, *, rule: str = "greedy") -> dict[str, Any]:
    """The trained policy (under ``rule``), random actions and the scripted controller on the
    same starts, the stand-still returns, and :func:`fusionrl.evaluation.quality` (normalised
    score and friends)."""
    from fusionrl.evaluation import evaluate, load_configs, quality, references

    configs = load_configs()[: settings.cluster.eval_episodes]
    out: dict[str, Any] = {"episodes": int(len(configs)), "sensors": "all", "action_rule": rule}
    t0 = time.monotonic()
    policy = evaluate(
        str(policy_path), configs=configs, sensors="all", arena=settings.arena, rule=rule
    )
    policy_s = time.monotonic() - t0
    refs = references(configs, seed=0, arena=settings.arena)
    for name, result in (
        ("policy", policy),
        ("random", refs["random"]),
        ("scripted", refs["scripted"]),
    ):
        out[name] = {
            **{k: _plain(v) for k, v in result.summary().items()},
            "returns": [float(r) for r in result.returns],
        }
    out["policy"]["eval_s"] = round(policy_s, 2)
    out["stand_still"] = {"median_return": float(np.median(refs["stand-still"]))}
    out["quality"] = quality(policy, refs)
    return out


def _record(
    settings: Settings, policy_path: Path | None, out_dir: Path, console: Any
) -> dict[str, Any] | None:
    """A GIF of one greedy episode of the trained policy (the first evaluation start)."""
    if policy_path is None:
        return None
    from fusionrl.actors.episode import greedy_policy, record_episode

    try:
        return record_episode(greedy_policy(policy_path), out_dir, config=settings.arena, seed=0)
    except (OSError, ValueError) as exc:  # a render must not lose the run's summary
        console.print(f"[yellow]no episode GIF: {exc}[/]")
        return None


def _summary_of(settings: Settings, path: Path, *, rule: str = "greedy") -> dict[str, Any]:
    """The evaluation summary of a weights file on the same starts under an action rule (the
    final weights beside the delivered best ones; the delivered ones under the rule they do not
    ship with, ``fusionrl.core.action_rule.choose``)."""
    from fusionrl.evaluation import evaluate, load_configs

    configs = load_configs()[: settings.cluster.eval_episodes]
    result = evaluate(str(path), configs=configs, sensors="all", arena=settings.arena, rule=rule)
    return {k: _plain(v) for k, v in result.summary().items()}


def _print_quality(console: Any, evaluation: dict[str, Any]) -> None:
    """The trained policy beside stand-still, random and scripted, on the same starts."""
    from rich.table import Table

    q = evaluation["quality"]
    rule = evaluation.get("action_rule", "greedy")
    table = Table(
        title=f"{rule} evaluation on {evaluation['episodes']} fixed starts · normalised score "
        f"{q['normalised_score']:.2f} (0: random, 1: scripted)",
        caption="best: the weights the evaluator scored best on its own starts (the run's "
        "policy); final: the last weights"
        if evaluation.get("choice") == "best"
        else None,
    )
    for col in ("policy", "median return", "within 10 cm", "grips the can"):
        table.add_column(col, justify="right")

    table.add_row(
        "trained (best on the evaluator's starts)"
        if evaluation.get("choice") == "best"
        else "trained",
        f"{q['median_return']:.2f}",
        f"{100 * q['within_10cm']:.0f}%",
        f"{100 * q['success_rate']:.0f}%",
    )
    for key, name in (
        ("final", "trained (final)"),
        ("no_undo", "trained, no-undo rule (no move undoes the last)"),
        ("greedy", "trained, greedy (the paper's argmax)"),
    ):
        if key not in evaluation:
            continue
        f = evaluation[key]
        table.add_row(
            name,
            f"{f['median_return']:.2f}",
            f"{100 * f['within_10cm']:.0f}%",
            f"{100 * f['success_rate']:.0f}%",
        )
    for name in ("stand_still", "random", "scripted"):
        near = q.get(f"{name}_within_10cm")
        table.add_row(
            name.replace("_", "-"),
            f"{q[f'{name}_median_return']:.2f}",
            "" if near is None or near != near else f"{100 * near:.0f}%",
            f"{100 * q[f'{name}_success_rate']:.0f}%",
        )
    console.print(table)


def _plain(v: Any) -> Any:
    try:
        return float(v) if not isinstance(v, bool | int | str) else v
    except (TypeError, ValueError):
        return str(v)


def write_plot(
    path: Path,
    series: dict[str, list[float]],
    evaluation: dict[str, Any] | None,
    curve: dict[str, list[float]] | None = None,
) -> None:
    """One PNG: avg max Q and loss over learner steps, the evaluation returns, and the
    evaluator's learning curve (``evaluator_series``) when there is one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = curve or {"learner_step": []}
    fig, axes = plt.subplots(1, 4, figsize=(20, 4))
    if curve["learner_step"]:
        ax = axes[3]
        ax.plot(curve["learner_step"], curve["within_10cm"], marker="o", label="within 10 cm")
        ax.plot(curve["learner_step"], curve["success_rate"], marker="o", label="grips the can")
        ax.plot(
            curve["learner_step"],
            curve["normalised_score"],
            marker=".",
            ls="--",
            label="normalised score",
        )
        ax.set(title="learning curve (evaluator, greedy)", xlabel="learner steps", ylim=(-0.05, 1))
        ax.legend(loc="upper left")
    else:
        axes[3].set_axis_off()
    steps = series["learner_steps"]
    axes[0].plot(steps, series["avg_max_q"], lw=1)
    axes[0].set(title="average max_a Q per minibatch", xlabel="learner steps", ylabel="Q")
    axes[1].plot(steps, series["loss"], lw=1, color="tab:red")
    axes[1].set(
        title="loss (pseudo-Huber)", xlabel="learner steps", yscale="log" if steps else "linear"
    )
    if evaluation is not None:
        names = [n for n in ("policy", "random", "scripted") if n in evaluation]
        axes[2].boxplot([evaluation[n]["returns"] for n in names], showmeans=True)
        axes[2].set_xticks(range(1, len(names) + 1), ["trained (greedy)", *names[1:]])
        if "stand_still" in evaluation:
            still = evaluation["stand_still"]["median_return"]
            axes[2].axhline(still, ls="--", lw=1, color="grey", label="stand-still (median)")
            axes[2].legend(loc="lower right")
        axes[2].set(title=f"returns on {evaluation['episodes']} fixed starts", ylabel="return")
    else:
        axes[2].set_axis_off()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def stamp_rule(paths: list[Path | None], rule: str, console: Any) -> list[str]:
    """Record ``rule`` in each weights file of ``paths`` (its tensors untouched,
    :func:`fusionrl.models.weights.stamp_action_rule`); the files stamped. A file that cannot
    be stamped is reported and left as it is: a run's summary must not be lost to it."""
    from fusionrl.models.weights import stamp_action_rule

    done = []
    for path in paths:
        if path is None:
            continue
        try:
            stamp_action_rule(path, rule)
        except (OSError, ValueError) as exc:  # WeightsError is a ValueError
            console.print(f"[yellow]action rule not recorded in {path}: {exc}[/]")
            continue
        done.append(str(path))
    return done


def finish_run(
    settings: Settings,
    result: RunResult,
    *,
    run_dir: Path,
    console: Any,
    evaluate: bool = True,
    seed: int | None = None,
) -> RunSummary:
    """Stamp the delivered weights with ``cluster.action_rule``, evaluate under it (unless
    ``cluster.evaluate`` or ``evaluate`` is off), write ``summary.json`` and the plot. ``seed``
    is the run seed the role seeds were derived from (``--seed``); the summary
    (:class:`fusionrl.core.summary.RunSummary`) also records the git commit, the package
    versions and every setting (:func:`fusionrl.core.provenance.provenance`)."""

    evaluation: dict[str, Any] | None = None
    t0 = time.monotonic()
    # The run's policy: the weights the evaluator scored best on its own starts, else the last.
    delivered = result.best_path or result.policy_path
    rule = settings.cluster.action_rule
    stamped = stamp_rule([result.best_path, result.policy_path], rule, console)
    if settings.cluster.evaluate and evaluate:
        if delivered is None:
            console.print("[yellow]no weights were received from the learner: no evaluation[/]")
        else:
            how = "greedily" if rule == "greedy" else f"under the {rule} rule"
            console.print(
                f"evaluating {settings.learner.architecture} {how} beside stand-still, random "
                "and the scripted controller..."
            )
            evaluation = _evaluate(settings, delivered, rule=rule)
            evaluation["choice"] = "best" if result.best_path else "final"
            if rule == "greedy":
                evaluation["no_undo"] = _summary_of(settings, delivered, rule="no-undo")
            else:
                evaluation["greedy"] = _summary_of(settings, delivered, rule="greedy")
            if result.best_path is not None and result.policy_path is not None:
                evaluation["final"] = _summary_of(settings, result.policy_path, rule=rule)
    eval_s = time.monotonic() - t0
    episode = _record(settings, delivered, run_dir / "plots", console)
    series = learner_series(result.stats_path)
    plot_path = run_dir / "plots" / "training.png"
    write_plot(plot_path, series, evaluation, evaluator_series(result.stats_path))
    speed = rates(result.stats_path, learner_steps=result.learner_steps, env_steps=result.env_steps)
    summary = run_summary(
        settings,
        ended_by=result.reason,
        learner_steps=result.learner_steps,
        policy=delivered,
        seed=seed,
    )
    summary.update(
        {
            "budget": {
                "total_updates": settings.learner.total_updates,
                "actors": settings.cluster.actors,
                "envs_per_actor": settings.actor.num_envs,
                "replay_capacity": settings.replay.capacity,
                "min_size_to_sample": settings.replay.min_size_to_sample,
                "wall_limit_s": settings.cluster.wall_limit_s,
            },
            "wall_s": round(result.wall_s + eval_s, 1),
            "train_wall_s": round(result.wall_s, 1),
            "eval_s": round(eval_s, 1),
            "env_steps": result.env_steps,
            "updates_per_s": speed["updates_per_s"],
            "env_steps_per_s": speed["env_steps_per_s"],
            "restarts": {k: v for k, v in result.restarts.items() if v},
            "cpu": cpu_shares(result.cpu_s, result.host_cpu),
            "final_policy": str(result.policy_path) if result.policy_path else None,
            "action_rule": rule,
            "action_rule_recorded_in": stamped,
            "plot": str(plot_path),
            "episode": episode,
            "evaluation": evaluation,
        }
    )
    write_summary(run_dir / SUMMARY_FILE, summary)
    console.print(
        f"wall {summary['wall_s']} s, {summary['updates_per_s']} updates/s, "
        f"{summary['env_steps_per_s']} env steps/s"
    )
    if (line := _cpu_line(summary["cpu"])) is not None:
        console.print(line)
    if evaluation is not None:
        _print_quality(console, evaluation)
    console.print(f"summary: {run_dir / SUMMARY_FILE}   plot: {plot_path}")
    if episode is not None:
        console.print(f"episode of the trained policy: {episode['gif']}")
    return summary
