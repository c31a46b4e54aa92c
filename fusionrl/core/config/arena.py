"""The simulated arena: backend, batch size and the unreliable-sensor model."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionrl.core.config.base import RoleConfig


class ArenaConfig(RoleConfig):
    backend: Literal["pybullet", "vector"] = Field(
        "vector", description="Ray casting and collision backend; vector steps K arenas at once."
    )
    max_episode_steps: int = Field(100, ge=1, description="Time limit (paper Sec. V: 100 steps).")
    sensor_offline_episode_p: float = Field(
        0.0, ge=0, le=1, description="Probability a remote sensor is offline for a whole episode."
    )
    sensor_offline_step_p: float = Field(
        0.0, ge=0, le=1, description="Probability a remote sensor misses one step's scan."
    )
    grip_tolerance_m: float = Field(
        0.05,
        gt=0,
        le=0.5,
        description="A grip succeeds with the can's centre this close to the grip spot (our "
        "choice, docs/arena.md: above the 4.2 cm the 6 cm translation lattice guarantees).",
    )
    grip_feedback_reach_m: float = Field(
        0.0,
        ge=0,
        le=0.3,
        description="0: the paper's simulated grip (the can within grip_tolerance_m of the grip "
        "spot). > 0: the grip of its real robot (Sec. V-D), which estimates the can from the "
        "robot lidar's last scan and reaches to it: it also succeeds where the estimate lies "
        "within this distance of the grip spot and within grip_tolerance_m of the can.",
    )
    failed_grip_penalty: bool = Field(
        True,
        description="A grip away from the grip spot costs -1, as a collision does (our choice: "
        "the paper names -1 for collisions only). False: it is a step that changes nothing and "
        "earns the distance reward.",
    )
    ray_dropout_p: float = Field(
        0.0, ge=0, le=1, description="Probability a single ray reads 0 (no echo)."
    )

    def fault_free(self) -> ArenaConfig:
        """These settings on the vector backend with the fault model off (no sensor offline,
        no ray dropout): what an evaluation runs, so that only its sensor set decides what is
        missing."""
        return self.model_copy(
            update={
                "backend": "vector",
                "sensor_offline_episode_p": 0.0,
                "sensor_offline_step_p": 0.0,
                "ray_dropout_p": 0.0,
            }
        )
