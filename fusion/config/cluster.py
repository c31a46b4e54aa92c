"""The local supervisor of `fusion train`: which processes, where the run writes."""

from __future__ import annotations

from pydantic import Field

from fusion.config.base import RoleConfig


class ClusterConfig(RoleConfig):
    actors: int = Field(2, ge=0, le=256, description="Actor processes to start.")
    runs_dir: str = Field("runs", description="Everything a run writes goes under runs_dir/<run>/.")
    router_port: int = Field(
        0, ge=0, le=65535, description="Port of the local router (0: a free one)."
    )
    restart_backoff_s: float = Field(
        1.0, gt=0, description="Wait before restarting a crashed child."
    )
    eval_episodes: int = Field(
        100, ge=1, description="Start configurations of the final evaluation."
    )
    wall_limit_s: float | None = Field(None, gt=0, description="Stop training after this long.")
