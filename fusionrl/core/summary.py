"""``summary.json``: what a run leaves beside its files when it ends, one schema for every writer.

Two writers, one schema (:class:`RunSummary`): a local run, `fusion train` / `fusion refine`
(:func:`fusionrl.app.summary.finish_run`), and a cluster's learner when it stops
(:func:`fusionrl.learner.cli.learner_summary`, in its checkpoint folder). Both start from
:func:`run_summary` (the fields every summary has) and add their own; :func:`write_summary`
writes, :func:`read_summary` reads.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypedDict, cast

from fusionrl.core.config import Settings
from fusionrl.core.fileio import atomic_write_text
from fusionrl.core.provenance import provenance

__all__ = ["SUMMARY_FILE", "RunSummary", "read_summary", "run_summary", "write_summary"]

SUMMARY_FILE = "summary.json"


class RunSummary(TypedDict, total=False):
    """The fields of ``summary.json``; those of :func:`run_summary` are in every one."""

    # every summary
    run: str
    architecture: str
    mode: str  # the learner's mode: dqn or refine
    ended_by: str  # budget, wall-limit, interrupted (a local run), signal (a learner)
    learner_steps: int | None
    total_updates: int
    policy: str | None  # the weights the run delivered (a path), None: none
    seed: int | None  # provenance (fusionrl.core.provenance.provenance) from here to settings
    seeds: dict[str, Any]
    git: dict[str, Any]
    versions: dict[str, str | None]
    settings: dict[str, Any]
    # a cluster's learner
    weights_version: int | None
    # a local run (fusion train, fusion refine)
    budget: dict[str, Any]
    wall_s: float
    train_wall_s: float
    eval_s: float
    env_steps: int
    updates_per_s: float | None
    env_steps_per_s: float | None
    restarts: dict[str, int]
    cpu: dict[str, Any]
    final_policy: str | None
    action_rule: str  # the rule the policy ships with (cluster.action_rule), judged under
    action_rule_recorded_in: list[str]  # the weights files stamped with it
    plot: str
    episode: dict[str, Any] | None
    evaluation: dict[str, Any] | None
    # fusion refine
    teacher: str | None
    refined_weights: str | None


def run_summary(
    settings: Settings,
    *,
    ended_by: str,
    learner_steps: int | None,
    policy: str | Path | None,
    seed: int | None = None,
) -> RunSummary:
    """The fields every summary has: the run, its model and budget, how it ended, what it
    delivered, and where it came from (``seed`` is the run seed of ``--seed``, None when the
    settings' own seeds ran)."""
    summary: RunSummary = {
        "run": settings.zenoh.run,
        "architecture": settings.learner.architecture,
        "mode": settings.learner.mode,
        "ended_by": ended_by,
        "learner_steps": learner_steps,
        "total_updates": settings.learner.total_updates,
        "policy": None if policy is None else str(policy),
    }
    summary.update(cast(RunSummary, provenance(settings, seed=seed)))
    return summary


def write_summary(path: Path, summary: RunSummary) -> None:
    """``summary`` as indented JSON at ``path``, atomically (a reader never sees half of it)."""
    atomic_write_text(path, json.dumps(summary, indent=2) + "\n")


def read_summary(path: Path) -> RunSummary:
    """The summary at ``path`` (OSError, ValueError as json.loads raises them; ValueError where
    it is not a JSON object)."""
    doc = json.loads(Path(path).read_text())
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a summary is a JSON object, got {type(doc).__name__}")
    return cast(RunSummary, doc)
