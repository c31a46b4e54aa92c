"""The search-and-pick arena (paper Sec. III, V) as Gymnasium envs on two backends.

Public names: :class:`SearchPickEnv` (one arena, ``backend="pybullet"`` or ``"vector"``),
:class:`VectorArena` (K arenas on the vector backend, a ``gymnasium.vector.VectorEnv``),
:mod:`world` (geometry, actions, rules), :func:`make_backend`, :data:`BACKENDS`,
:data:`ENV_ID`. pybullet is imported only when its backend is made.
"""

from __future__ import annotations

from actors.arena import world
from actors.arena.core import BACKENDS, ArenaBatch, make_backend
from actors.arena.env import SearchPickEnv, VectorArena, observation_space
from actors.arena.world import ACTIONS, NUM_ACTIONS, NUM_BEAMS, NUM_SENSORS

ENV_ID = "fusion/SearchPick-v0"

__all__ = [
    "ACTIONS",
    "BACKENDS",
    "ENV_ID",
    "NUM_ACTIONS",
    "NUM_BEAMS",
    "NUM_SENSORS",
    "ArenaBatch",
    "SearchPickEnv",
    "VectorArena",
    "make_backend",
    "observation_space",
    "world",
]
