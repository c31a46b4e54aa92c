"""Guided exploration: a share of the episodes is driven by the scripted controller.

Epsilon-greedy exploration rarely reaches the grip spot and grips there early in training, so
the replay holds few of the transitions that carry the task's value. With
``actor.guided_episode_p`` = p, each new episode is, with probability p, driven by
:mod:`fusionrl.arena.scripted` (which reads the true poses from the simulator) with
``actor.guided_epsilon`` random actions mixed in; every other episode acts as before. The
transitions are stored like any other: DQN learns off-policy from them, and the networks only
ever see the lidars. Guidance stops after ``actor.guided_until_updates`` learner steps.

A hand-over (``actor.guided_handover_steps`` = H > 0): a guided episode lets the policy act for
a number of steps drawn uniformly from 0..H, then the controller takes over from wherever the
robot is. The controller then shows the way out of the states the policy itself reaches (pressed
against a wall, hovering beside the can), not only from the start configurations ("roll in with
the learner, roll out with the expert", as in AggreVaTe, Ross and Bagnell 2014). H = 0 is
guidance from the first step.

A rescue (``actor.guided_rescue_steps`` = W > 0): in an episode the policy drives, when the grip
spot has come no nearer to the can by ``actor.guided_rescue_progress_m`` over the last W steps
(cycling between a few poses, pressing on a wall, hovering beside the can without gripping), the
controller takes over for the rest of the episode. Its actions there are demonstrations like a
guided episode's (:attr:`Guide.expert`), so the margin loss (``learner.demo_margin_weight``)
learns the way out on exactly the states where the greedy policy gets stuck, as an expert who
intervenes when the learner fails does in HG-DAgger (Kelly et al. 2019). The guided episodes'
draw is unchanged, and so is their random stream.

This exists only in simulation, where the poses are known.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fusionrl.arena import world
from fusionrl.arena.scripted import ScriptedDriver
from fusionrl.core.spec import NUM_ACTIONS

if TYPE_CHECKING:
    from fusionrl.core.config import ActorConfig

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
        handover_steps: int = 0,
        rescue_steps: int = 0,
        rescue_progress_m: float = 0.06,
    ) -> None:
        if not 0.0 <= episode_p <= 1.0:
            raise ValueError(f"guided_episode_p: need a probability, got {episode_p}")
        if handover_steps < 0:
            raise ValueError(f"guided_handover_steps: need >= 0, got {handover_steps}")
        if rescue_steps < 0:
            raise ValueError(f"guided_rescue_steps: need >= 0, got {rescue_steps}")
        if rescue_progress_m <= 0:
            raise ValueError(f"guided_rescue_progress_m: need > 0, got {rescue_progress_m}")
        self.episode_p = episode_p
        self.epsilon = epsilon
        self.until_updates = until_updates
        self.handover_steps = handover_steps
        self.rng = rng
        self.driver = ScriptedDriver(num_envs)
        self.guided = np.zeros(num_envs, dtype=bool)
        # the last override's arenas whose action was the controller's (not a random one)
        self.expert = np.zeros(num_envs, dtype=bool)
        # the controller drives arena i now (a guided episode before its hand-over: not yet)
        self.driving = np.zeros(num_envs, dtype=bool)
        self.take_over_at = np.zeros(num_envs, dtype=np.int64)
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.can = np.zeros((num_envs, 2))  # each episode's can
        self.episodes = 0
        self.guided_episodes = 0
        self.rescue_steps = rescue_steps
        self.rescue_progress_m = rescue_progress_m
        # the last rescue_steps + 1 grip-spot distances of each arena, by step modulo their count
        self.distances = np.zeros((num_envs, rescue_steps + 1))
        self.rescued = np.zeros(num_envs, dtype=bool)  # this episode was taken over by a rescue
        self.rescues = 0
        self.rescuing = False  # guidance active at the last new episodes (guided_until_updates)

    @classmethod
    def from_config(cls, num_envs: int, cfg: ActorConfig, rng: np.random.Generator) -> Guide:
        """The guide an actor's settings ask for (``actor.guided_*``)."""
        return cls(
            num_envs,
            episode_p=cfg.guided_episode_p,
            epsilon=cfg.guided_epsilon,
            until_updates=cfg.guided_until_updates,
            handover_steps=cfg.guided_handover_steps,
            rescue_steps=cfg.guided_rescue_steps,
            rescue_progress_m=cfg.guided_rescue_progress_m,
            rng=rng,
        )

    @property
    def enabled(self) -> bool:
        return self.episode_p > 0.0 or self.rescue_steps > 0

    def active(self, learner_step: int) -> bool:
        return self.enabled and (self.until_updates is None or learner_step < self.until_updates)

    def new_episodes(
        self, rows: np.ndarray, robot: np.ndarray, can: np.ndarray, *, learner_step: int
    ) -> None:
        """Arenas ``rows`` start episodes from these poses: draw which of them are guided."""
        self.rescuing = self.rescue_steps > 0 and self.active(learner_step)
        for i in np.asarray(rows, dtype=np.int64):
            self.episodes += 1
            self.steps[i] = 0
            self.driving[i] = False
            self.rescued[i] = False
            self.can[i] = np.asarray(can[i], dtype=float)
            self.guided[i] = (
                self.episode_p > 0.0
                and self.active(learner_step)
                and self.rng.random() < self.episode_p
            )
            if self.guided[i]:
                self.guided_episodes += 1
                self.take_over_at[i] = (
                    self.rng.integers(0, self.handover_steps + 1) if self.handover_steps else 0
                )
                if self.take_over_at[i] == 0:
                    self._take_over(int(i), robot[i])

    def _take_over(self, i: int, robot: np.ndarray) -> None:
        self.driver.start(i, robot, self.can[i])
        self.driving[i] = True

    def _rescue(self, robot: np.ndarray) -> None:
        """Take over the policy's episodes that made no progress over the last W steps."""
        rows = np.flatnonzero(~self.guided)
        if rows.size == 0:
            return
        w = self.rescue_steps
        steps = self.steps[rows]
        d = world.can_distances(np.asarray(robot, float)[rows], self.can[rows])
        self.distances[rows, steps % (w + 1)] = d
        before = self.distances[rows, (steps - w) % (w + 1)]  # w steps ago (this episode's)
        stuck = (steps >= w) & (before - d < self.rescue_progress_m)
        for i in rows[stuck]:
            self.guided[i] = self.rescued[i] = True
            self.rescues += 1
            self._take_over(int(i), robot[i])

    def override(self, actions: np.ndarray, robot: np.ndarray) -> np.ndarray:
        """The actions with the driven arenas' replaced by the controller's (or a random one);
        :attr:`expert` marks the arenas whose action is now the controller's own."""
        self.expert[:] = False
        if self.rescuing:
            self._rescue(robot)
        if not self.guided.any():
            return actions
        for i in np.flatnonzero(self.guided & ~self.driving):
            if self.steps[i] >= self.take_over_at[i]:  # the hand-over: from where it is now
                self._take_over(int(i), robot[i])
        out = np.array(actions, dtype=np.int64, copy=True)
        for i in np.flatnonzero(self.guided & self.driving):
            if self.rng.random() < self.epsilon:
                out[i] = self.rng.integers(0, NUM_ACTIONS)
            else:
                out[i] = self.driver.act(int(i), robot[i])
                self.expert[i] = True
        return out

    def observe(self, actions: np.ndarray, collision: np.ndarray) -> None:
        """What the arenas did this step (keeps each controller's turn count)."""
        self.steps += 1
        for i in np.flatnonzero(self.guided & self.driving):
            self.driver.done(int(i), int(actions[i]), bool(collision[i]))

    def share(self) -> float:
        return self.guided_episodes / self.episodes if self.episodes else 0.0

    def rescue_share(self) -> float:
        """The share of episodes a rescue took over."""
        return self.rescues / self.episodes if self.episodes else 0.0
