"""Guided exploration: a share of the episodes is driven by the scripted controller.

Epsilon-greedy exploration rarely reaches the grip spot and grips there early in training, so
the replay holds few of the transitions that carry the task's value. With
``actor.guided_episode_p`` = p, each new episode is, with probability p, driven by
:mod:`actors.scripted` (which reads the true poses from the simulator) with
``actor.guided_epsilon`` random actions mixed in; every other episode acts as before. The
transitions are stored like any other: DQN learns off-policy from them, and the networks only
ever see the lidars. Guidance stops after ``actor.guided_until_updates`` learner steps.
This exists only in simulation, where the poses are known.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from actors.scripted import ScriptedDriver
from fusion.spec import NUM_ACTIONS

if TYPE_CHECKING:
    from fusion.config import ActorConfig

__all__ = ["Guide"]


class Guide:
    """Which of K arenas are guided this episode, and their scripted actions."""

    def __init__(
        self,
        num_envs: int,
        *,
        episode_p: float,
        epsilon: float,
        until_updates: int | None,
        rng: np.random.Generator,
    ) -> None:
        if not 0.0 <= episode_p <= 1.0:
            raise ValueError(f"guided_episode_p: need a probability, got {episode_p}")
        self.episode_p = episode_p
        self.epsilon = epsilon
        self.until_updates = until_updates
        self.rng = rng
        self.driver = ScriptedDriver(num_envs)
        self.guided = np.zeros(num_envs, dtype=bool)
        self.episodes = 0
        self.guided_episodes = 0

    @classmethod
    def from_config(cls, num_envs: int, cfg: ActorConfig, rng: np.random.Generator) -> Guide:
        """The guide an actor's settings ask for (``actor.guided_*``)."""
        return cls(
            num_envs,
            episode_p=cfg.guided_episode_p,
            epsilon=cfg.guided_epsilon,
            until_updates=cfg.guided_until_updates,
            rng=rng,
        )

    @property
    def enabled(self) -> bool:
        return self.episode_p > 0.0

    def active(self, learner_step: int) -> bool:
        return self.enabled and (self.until_updates is None or learner_step < self.until_updates)

    def new_episodes(
        self, rows: np.ndarray, robot: np.ndarray, can: np.ndarray, *, learner_step: int
    ) -> None:
        """Arenas ``rows`` start episodes from these poses: draw which of them are guided."""
        for i in np.asarray(rows, dtype=np.int64):
            self.episodes += 1
            self.guided[i] = self.active(learner_step) and self.rng.random() < self.episode_p
            if self.guided[i]:
                self.guided_episodes += 1
                self.driver.start(int(i), robot[i], can[i])

    def override(self, actions: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """The actions with the guided arenas' replaced by the controller's (or a random one)."""
        if not self.guided.any():
            return actions
        out = np.array(actions, dtype=np.int64, copy=True)
        for i in np.flatnonzero(self.guided):
            if self.rng.random() < self.epsilon:
                out[i] = self.rng.integers(0, NUM_ACTIONS)
            else:
                out[i] = self.driver.act(int(i), robot[i])
        return out

    def observe(self, actions: np.ndarray, collision: np.ndarray) -> None:
        """What the guided arenas did this step (keeps each controller's turn count)."""
        for i in np.flatnonzero(self.guided):
            self.driver.done(int(i), int(actions[i]), bool(collision[i]))

    def share(self) -> float:
        return self.guided_episodes / self.episodes if self.episodes else 0.0
