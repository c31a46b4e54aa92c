"""The reference policies every evaluation is shown beside, on the same starts: uniform random
actions, the scripted controller that knows the true poses (fusionrl/arena/scripted.py), and
standing still (the start's reward for every step: what a policy that never moves collects).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from fusionrl.evaluation.rollout import evaluate
from fusionrl.evaluation.scores import WITHIN_M
from fusionrl.evaluation.starts import check_configs

if TYPE_CHECKING:
    from fusionrl.core.config import ArenaConfig

__all__ = ["REFERENCES", "references", "stand_still_returns"]

REFERENCES = ("random", "scripted", "stand-still")


def stand_still_returns(configs: np.ndarray, arena: ArenaConfig | None = None) -> np.ndarray:
    """(N,) return of never moving from each start: the start's reward for every step."""
    from fusionrl.arena import world
    from fusionrl.core.config import ArenaConfig

    configs = check_configs(configs, where="configs")
    cfg = arena or ArenaConfig()
    per_step = world.distance_rewards(_start_distances(configs)).astype(np.float64)
    return per_step * cfg.max_episode_steps


def _start_distances(configs: np.ndarray) -> np.ndarray:
    from fusionrl.arena import world

    return world.can_distances(configs[:, :3], configs[:, 3:])


def references(
    configs: np.ndarray, *, seed: int = 0, arena: ArenaConfig | None = None
) -> dict[str, Any]:
    """The three references on ``configs``: random and scripted :class:`EvalResult` records and
    the stand-still returns, as ``{"random": ..., "scripted": ..., "stand-still": ndarray}``."""
    return {
        "random": evaluate("random", configs=configs, seed=seed, arena=arena),
        "scripted": evaluate("scripted", configs=configs, seed=seed, arena=arena),
        "stand-still": stand_still_returns(configs, arena),
        "stand-still-within": float(np.mean(_start_distances(configs) <= WITHIN_M)),
    }
