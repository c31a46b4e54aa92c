"""Exploration: the epsilon of each actor and epsilon-greedy action choice (paper Sec. V).

The paper: "All agents use epsilon-greedy exploration with epsilon = 1 at the start and
exponentially annealed to epsilon = 0.1." We anneal as a function of the *learner's* step (read
from the weights' metadata), not of the actor's own env steps, so every actor, including one
that joins late or restarts, explores at the same rate at the same point of training.

Ape-X (Horgan et al. 2018) instead gives actor i of N a fixed epsilon
``0.4 ** (1 + i / (N - 1) * alpha)``, alpha = 7; it is offered as an option.

:class:`SensorHiding` hides remote sensors from the policy's input for whole episodes: with it a
refinement student gathers its own experience the way it will be used, on the robot's lidar
alone or with one corner (``fusion refine --data student``, docs/learning.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusionrl.core.config import ActorConfig

__all__ = [
    "EpsilonSchedule",
    "SensorHiding",
    "annealed_epsilon",
    "apex_epsilon",
    "epsilon_greedy",
    "schedule_from_config",
]


def annealed_epsilon(learner_step: int, *, start: float, end: float, decay_updates: float) -> float:
    """``max(end, start * exp(-learner_step / decay_updates))``: 1 -> 0.1 exponentially (Sec. V)."""
    if decay_updates <= 0:
        raise ValueError(f"decay_updates must be > 0, got {decay_updates}")
    if learner_step < 0:
        raise ValueError(f"learner_step must be >= 0, got {learner_step}")
    return max(end, start * math.exp(-learner_step / decay_updates))


def apex_epsilon(
    actor_index: int, num_actors: int, *, alpha: float = 7.0, base: float = 0.4
) -> float:
    """Ape-X: fixed epsilon ``base ** (1 + i / (N - 1) * alpha)`` of actor i (N = 1: ``base``)."""
    if num_actors < 1:
        raise ValueError(f"num_actors must be >= 1, got {num_actors}")
    i = actor_index % num_actors
    if num_actors == 1:
        return base
    return float(base ** (1.0 + i / (num_actors - 1) * alpha))


@dataclass(frozen=True)
class EpsilonSchedule:
    """Epsilon as a function of the learner's step.

    ``fixed`` set: that epsilon always (Ape-X, or a greedy teacher); otherwise the annealing.
    """

    start: float = 1.0
    end: float = 0.1
    decay_updates: float = 100_000.0
    fixed: float | None = None

    def __call__(self, learner_step: int) -> float:
        if self.fixed is not None:
            return self.fixed
        return annealed_epsilon(
            learner_step, start=self.start, end=self.end, decay_updates=self.decay_updates
        )


def schedule_from_config(cfg: ActorConfig, *, actor_index: int) -> EpsilonSchedule:
    """The schedule an actor runs: greedy (fixed), Ape-X (fixed per actor) or annealed."""
    if cfg.policy == "greedy":
        return EpsilonSchedule(fixed=cfg.greedy_epsilon)
    if cfg.apex_epsilons:
        return EpsilonSchedule(
            fixed=apex_epsilon(actor_index, cfg.apex_num_actors, alpha=cfg.apex_alpha)
        )
    return EpsilonSchedule(
        start=cfg.epsilon_start, end=cfg.epsilon_end, decay_updates=cfg.epsilon_decay_updates
    )


def epsilon_greedy(
    q_values: np.ndarray, epsilon: float, rng: np.random.Generator, *, num_actions: int
) -> np.ndarray:
    """One action per row: argmax of ``q_values`` (K, A), or a uniform one with probability epsilon.

    Returns int64 actions of shape (K,). (Without any policy yet the actor draws uniform
    actions itself; there are no Q-values to pass.)
    """
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
    q = np.asarray(q_values)
    if q.ndim != 2 or q.shape[1] != num_actions:
        raise ValueError(f"q_values must have shape (K, {num_actions}), got {q.shape}")
    greedy = q.argmax(axis=1).astype(np.int64)
    if epsilon <= 0.0:
        return greedy
    explore = rng.random(q.shape[0]) < epsilon
    random_actions = rng.integers(0, num_actions, size=q.shape[0], dtype=np.int64)
    return np.where(explore, random_actions, greedy)


class SensorHiding:
    """Per arena and per episode, which remote sensors the *policy* does not see.

    Each remote sensor (1 and 2, the corners; never 0, the robot's own lidar) is hidden for a
    whole episode with probability ``p``, drawn again when that arena's episode ends. Only what
    the policy acts on changes: the experience keeps every sensor as recorded, so a teacher can
    still label it with all of them (Eq. 3). ``p = 0`` hides nothing and draws no numbers.
    """

    def __init__(self, num_envs: int, *, p: float, rng: np.random.Generator, num_sensors: int = 3):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must be in [0, 1], got {p}")
        if num_envs < 1 or num_sensors < 1:
            raise ValueError(
                f"need num_envs >= 1 and num_sensors >= 1, got {num_envs}, {num_sensors}"
            )
        self.p = p
        self._rng = rng
        self.shown = np.ones((num_envs, num_sensors), dtype=bool)
        self.new_episodes(np.arange(num_envs))

    @property
    def enabled(self) -> bool:
        return self.p > 0.0

    def new_episodes(self, envs: np.ndarray) -> None:
        """Draw the hidden sensors of the arenas ``envs`` (indices) for their new episodes."""
        envs = np.asarray(envs, dtype=np.int64)
        if not self.enabled or envs.size == 0:
            return
        self.shown[envs, 1:] = self._rng.random((envs.size, self.shown.shape[1] - 1)) >= self.p

    def apply(self, present: np.ndarray) -> np.ndarray:
        """``present`` (K, S) with the hidden sensors off: what the policy is given."""
        return np.asarray(present, dtype=bool) & self.shown
