"""Evaluation: how a policy is scored, on start configurations it has never seen (paper Sec.
V-B, V-C). Four ideas, one module each:

- :mod:`~fusionrl.evaluation.starts`: the start configurations (draw, save, load, digest);
- :mod:`~fusionrl.evaluation.policies`: what can be evaluated, as one ``fn(scans, present)``;
- :mod:`~fusionrl.evaluation.rollout`: the batched greedy roll-out, sensor sets, the corner
  swap, loops;
- :mod:`~fusionrl.evaluation.scores` and :mod:`~fusionrl.evaluation.references`: the record,
  its summary, and the score beside random actions, the scripted controller and standing still.

This layer sits above the simulator and the networks and below the roles: the evaluator
process, the robot side's plant and the application's commands all use it. The names below are
its public surface.
"""

from __future__ import annotations

from fusionrl.core.spec import SENSOR_SETS  # the core's: the config validates the names too
from fusionrl.evaluation.errors import EvalError
from fusionrl.evaluation.policies import PolicyFn, resolve_policy
from fusionrl.evaluation.references import REFERENCES, references, stand_still_returns
from fusionrl.evaluation.rollout import (
    CORNERS,
    LOOP_DISTINCT,
    LOOP_WINDOW,
    CornerSwap,
    LoopBook,
    apply_sensor_set,
    corner_pairing,
    evaluate,
    sensor_mask,
)
from fusionrl.evaluation.scores import WITHIN_M, EvalResult, normalised_score, quality, summarize
from fusionrl.evaluation.starts import (
    CONFIG_COLUMNS,
    DEFAULT_CONFIG_SEED,
    DEFAULT_CONFIGS,
    configs_digest,
    draw_configs,
    load_configs,
    save_configs,
)

__all__ = [
    "CONFIG_COLUMNS",
    "CORNERS",
    "DEFAULT_CONFIGS",
    "DEFAULT_CONFIG_SEED",
    "LOOP_DISTINCT",
    "LOOP_WINDOW",
    "REFERENCES",
    "SENSOR_SETS",
    "WITHIN_M",
    "CornerSwap",
    "EvalError",
    "EvalResult",
    "LoopBook",
    "PolicyFn",
    "apply_sensor_set",
    "configs_digest",
    "corner_pairing",
    "draw_configs",
    "evaluate",
    "load_configs",
    "normalised_score",
    "quality",
    "references",
    "resolve_policy",
    "save_configs",
    "sensor_mask",
    "stand_still_returns",
    "summarize",
]
