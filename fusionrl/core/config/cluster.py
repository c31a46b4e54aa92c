"""The local supervisor of `fusion train`: its processes, where a run writes, when it stops.

The quick run's budget and recipe are the ``local`` preset (:mod:`fusionrl.core.config.presets`).
"""

from __future__ import annotations

from pydantic import Field, ValidationInfo, field_validator

from fusionrl.core.action_rule import ActionRule
from fusionrl.core.config.base import RoleConfig


class ClusterConfig(RoleConfig):
    actors: int = Field(2, ge=0, le=256, description="Actor processes to start.")
    max_actors: int = Field(
        64,
        ge=0,
        le=256,
        description="Most actors `fusion scale actors N` may ask for; a larger N gets an error "
        "reply naming this field (the local router takes requests from anyone on the host).",
    )
    runs_dir: str = Field("runs", description="Everything a run writes goes under runs_dir/<run>/.")
    router_port: int = Field(
        7447,
        ge=0,
        le=65535,
        description="Loopback port of the local router (0: a free one; a busy port falls back "
        "to a free one, written to runs/<run>/endpoint).",
    )
    restart_backoff_s: float = Field(
        1.0, gt=0, description="Wait before restarting a crashed child."
    )
    restart_backoff_max_s: float = Field(
        30.0, gt=0, description="Cap of the exponential restart backoff (doubles per crash)."
    )
    healthy_after_s: float = Field(
        30.0, gt=0, description="A child that ran this long before crashing restarts its backoff."
    )
    max_consecutive_crashes: int = Field(
        6, ge=1, description="Crashes in a row of the router, replay or learner that end the run."
    )
    stop_timeout_s: float = Field(
        30.0, gt=0, description="SIGTERM to SIGKILL: time a child gets to checkpoint and exit."
    )
    startup_timeout_s: float = Field(60.0, gt=0, description="Longest wait for the router's port.")
    budget_grace_s: float = Field(
        20.0, gt=0, description="After the learner reports its budget, time it gets to exit itself."
    )
    stats_period_s: float = Field(
        1.0, gt=0, description="Seconds between supervisor stats records."
    )
    evaluate: bool = Field(
        True, description="Evaluate the trained policy against random at the end."
    )
    eval_episodes: int = Field(
        100, ge=1, description="Start configurations of the final evaluation."
    )
    action_rule: ActionRule = Field(
        "greedy",
        description="The action rule the run's policy ships with: the final evaluation's "
        "headline is judged under it, and it is recorded in the weights the run delivers "
        "(checkpoints/best.safetensors and policy.safetensors, the action_rule metadata of "
        "fusionrl.models.weights), which fusion eval, fusion export and the robot side then act "
        "under unless told otherwise. greedy: the paper's argmax; no-undo: the argmax among the "
        "moves that do not undo the last one (fusionrl.core.action_rule.choose).",
    )
    wall_limit_s: float | None = Field(None, gt=0, description="Stop training after this long.")
    evaluator: bool = Field(
        True, description="Start an evaluator process (learning curves, stats/evaluator/*)."
    )

    @field_validator("max_actors")
    @classmethod
    def _actors_within_max(cls, v: int, info: ValidationInfo) -> int:
        actors = info.data.get("actors")
        if actors is not None and actors > v:
            raise ValueError(f"cluster.actors={actors} exceeds cluster.max_actors={v}")
        return v
