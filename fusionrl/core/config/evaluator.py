"""The evaluator: greedy learning-curve checkpoints of the newest weights during training."""

from __future__ import annotations

from pydantic import Field

from fusionrl.core.config.base import RoleConfig
from fusionrl.core.spec import SensorSet


class EvaluatorConfig(RoleConfig):
    period_updates: int = Field(
        5_000,
        ge=1,
        description="Evaluate the newest weights each time the learner passes a multiple of this.",
    )
    episodes: int = Field(
        50, ge=1, le=1000, description="Start configurations of each evaluation (fixed per run)."
    )
    seed: int = Field(
        7,
        description="Seed the evaluator's starts are drawn with (not the shipped 100 of the "
        "final evaluation, so a run is never tuned on those).",
    )
    sensors: tuple[SensorSet, ...] = Field(
        ("all",),
        min_length=1,
        description="Sensor sets each evaluation runs (Fig. 5): the first gives the plain "
        "evaluator/* figures and picks the best weights, every further set its own "
        "evaluator/<set>/* figures (fusion refine adds robot: the robot's lidar alone).",
    )
    tensorboard_dir: str | None = Field(None, description="TensorBoard folder; None: none.")
    best_path: str | None = Field(
        None,
        description="Keep the weights that scored best here (grips + share within 10 cm on the "
        "evaluator's starts, then median return): the run's policy, chosen on starts that the "
        "final evaluation never uses. None: keep nothing.",
    )
    ident: str = Field("evaluator", description="Id in stats/evaluator/<id>.")
