"""One run seed N, every role's seed derived from it (``fusion train --seed N``).

Each role gets its own stream of numpy's ``SeedSequence(N)``, spawned by the role's fixed
position in :data:`SEEDED_ROLES`, so the streams are independent of each other and of every
other N. The plain offsets the settings used before (every role N, actor i N + i) would give
seed 0's second actor the arenas and exploration of seed 1's first.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

__all__ = ["SEEDED_ROLES", "role_seeds", "seed_overrides", "settings_seeds"]

# The settings fields that seed something, in spawn order (never reorder: it changes every seed).
# actor.seed is a base to which each actor adds its index; evaluator.seed draws the evaluator's
# own starts, which pick the run's best weights (never the shipped 100 of the final evaluation).
SEEDED_ROLES: Final = ("actor", "learner", "replay", "evaluator")

# The shipped evaluation starts are draw_configs(100, seed=2017) (fusionrl/evaluation/): the
# evaluator must never select weights on them.
_SHIPPED_STARTS_SEED: Final = 2017


def role_seeds(seed: int) -> dict[str, int]:
    """Each role's seed for run seed ``seed`` (a non-negative int): 31-bit ints, so that every
    consumer (torch, numpy, an actor's base plus its index) takes them as they are."""
    if seed < 0:
        raise ValueError(f"seed: must be >= 0 (got {seed})")
    children = np.random.SeedSequence(seed).spawn(len(SEEDED_ROLES))
    out = {}
    for role, child in zip(SEEDED_ROLES, children, strict=True):
        value = int(child.generate_state(1, dtype=np.uint32)[0] >> 1)  # room for actor indices
        if role == "evaluator" and value == _SHIPPED_STARTS_SEED:
            value += 1
        out[role] = value
    return out


def seed_overrides(seed: int | None) -> dict[str, dict[str, Any]]:
    """The settings sections that ``--seed`` sets (none when ``seed`` is None)."""
    if seed is None:
        return {}
    return {role: {"seed": value} for role, value in role_seeds(seed).items()}


def settings_seeds(settings: Any) -> dict[str, int]:
    """The seeds a resolved :class:`fusionrl.core.config.Settings` runs with, per role."""
    return {role: int(getattr(settings, role).seed) for role in SEEDED_ROLES}
