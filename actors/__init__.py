"""Actors: the simulated arena and the actor process that steps it.

Importing ``actors`` registers the Gymnasium id ``fusion/SearchPick-v0`` (the issue asks for it
on import): ``gym.make("fusion/SearchPick-v0", backend="pybullet" | "vector")`` gives one
:class:`actors.arena.SearchPickEnv`, and ``gym.make_vec("fusion/SearchPick-v0", num_envs=K)``
gives :class:`actors.arena.VectorArena` (the registration's ``vector_entry_point``).
Registering is a dictionary insert; nothing heavy is imported here. Without an ``import actors``,
``gym.make("actors:fusion/SearchPick-v0")`` imports this package itself (Gymnasium's form for a
third-party env).
"""

from __future__ import annotations

import gymnasium as gym

from actors.arena import ENV_ID, SearchPickEnv, VectorArena

__all__ = ["ENV_ID", "SearchPickEnv", "VectorArena", "register_envs"]


def register_envs() -> None:
    """Register ``fusion/SearchPick-v0`` once (safe to call again)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="actors.arena.env:SearchPickEnv",
        vector_entry_point="actors.arena.env:VectorArena",
        # The env truncates at config.max_episode_steps itself (truncated, not terminated), so no
        # TimeLimit wrapper is added here.
        max_episode_steps=None,
    )


register_envs()
