"""The local supervisor of `fusion train`: its processes, where a run writes, the default budget.

``LOCAL_PRESET`` is the embedded default of ``fusion train`` / ``make run`` (preset ``local``):
the one place to change the quick run's budget. It must finish, evaluation included, within
15 minutes on a 2-core machine (issue 5), so it is far below the paper's 1.5M batches (Sec. V).
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from fusion.config.base import RoleConfig

# The quick local run (preset "local", what `fusion train` uses without --preset). Tuned on the
# 2-core development machine: see docs/training.md for the measured wall time and returns.
LOCAL_PRESET: dict[str, dict[str, Any]] = {
    "learner": {
        # ~190 updates/s on a quiet 2-core machine: about 5 minutes; the wall limit below
        # caps a slower machine (the evaluation still runs on what was learned by then).
        "total_updates": 60_000,
        "publish_period_updates": 100,
        "checkpoint_period_s": 30.0,
        # One torch thread: on 2 busy cores two intra-op threads ran 20x slower (OpenMP spinning).
        "threads": 1,
    },
    "replay": {"capacity": 100_000, "min_size_to_sample": 2_000, "snapshot_period_s": 120.0},
    # Sec. V anneals epsilon 1 -> 0.1; over a short budget the e-folding must be short too.
    # max_env_steps_per_s keeps actors from starving the learner of CPU on 2 cores.
    # e-folding = total_updates / 5: epsilon reaches 0.1 at ~45% of the budget.
    "actor": {"num_envs": 8, "epsilon_decay_updates": 12_000.0, "max_env_steps_per_s": 250.0},
    # 540 s of training + install + evaluation stays inside the 15 minutes of `make run`.
    "cluster": {"actors": 2, "wall_limit_s": 540.0, "eval_episodes": 100},
}


class ClusterConfig(RoleConfig):
    actors: int = Field(2, ge=0, le=256, description="Actor processes to start.")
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
    wall_limit_s: float | None = Field(None, gt=0, description="Stop training after this long.")
    evaluator: bool = Field(
        True, description="Start an evaluator process (learning curves, stats/evaluator/*)."
    )
