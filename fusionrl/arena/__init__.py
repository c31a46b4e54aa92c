"""The search-and-pick arena (paper Sec. III, V) as Gymnasium envs on two backends.

Public names: :class:`SearchPickEnv` (one arena, ``backend="pybullet"`` or ``"vector"``),
:class:`VectorArena` (K arenas on the vector backend, a ``gymnasium.vector.VectorEnv``),
:mod:`world` (geometry, actions, rules), :func:`make_backend`, :data:`BACKENDS`,
:data:`ENV_ID`. pybullet is imported only when its backend is made.

Importing this package registers the Gymnasium id ``fusion/SearchPick-v0`` (a dictionary
insert): ``gym.make("fusion/SearchPick-v0", backend="pybullet" | "vector")`` gives one
:class:`SearchPickEnv`, ``gym.make_vec("fusion/SearchPick-v0", num_envs=K)`` a
:class:`VectorArena`. Without an import, ``gym.make("fusionrl.arena:fusion/SearchPick-v0")``
imports this package itself (Gymnasium's form for a third-party env).
"""

from __future__ import annotations

import gymnasium as gym

from fusionrl.arena import world
from fusionrl.arena.core import BACKENDS, ArenaBatch, make_backend
from fusionrl.arena.env import SearchPickEnv, VectorArena, observation_space
from fusionrl.arena.world import ACTIONS, NUM_ACTIONS, NUM_BEAMS, NUM_SENSORS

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
    "register_envs",
    "world",
]


def register_envs() -> None:
    """Register ``fusion/SearchPick-v0`` once (safe to call again)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="fusionrl.arena.env:SearchPickEnv",
        vector_entry_point="fusionrl.arena.env:VectorArena",
        # The env truncates at config.max_episode_steps itself (truncated, not terminated), so no
        # TimeLimit wrapper is added here.
        max_episode_steps=None,
    )


register_envs()
