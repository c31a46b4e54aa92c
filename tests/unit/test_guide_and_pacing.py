"""Guided exploration (actors/guide.py) and acting paced to learning (actors/actor.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actors.actor import env_step_allowance
from actors.arena import VectorArena, world
from actors.guide import Guide


def test_pacing_allows_warmup_then_a_fixed_ratio_per_update() -> None:
    def allowed(step: int, rate: float | None, warmup: int) -> float:
        return env_step_allowance(
            learner_step=step, env_steps_per_update=rate, warmup_env_steps=warmup
        )

    assert allowed(0, None, 0) == math.inf  # no pacing
    assert allowed(0, 4.0, 1500) == 1500  # the warm-up before the first update
    assert allowed(250, 4.0, 1500) == 2500  # then 4 env steps per update
    assert allowed(-5, 4.0, 10) == 10


def test_no_guidance_leaves_every_action_alone() -> None:
    guide = Guide(4, episode_p=0.0, epsilon=0.1, until_updates=None, rng=np.random.default_rng(0))
    env = VectorArena(4, seed=1)
    env.reset(seed=1)
    guide.new_episodes(np.arange(4), *env.poses(), learner_step=0)
    actions = np.array([0, 1, 2, 3])
    assert guide.override(actions, env.poses()[0]) is actions
    assert not guide.enabled and guide.share() == 0.0


def test_guided_episodes_fetch_the_can_and_only_guided_rows_change() -> None:
    k = 16
    rng = np.random.default_rng(3)
    guide = Guide(k, episode_p=1.0, epsilon=0.0, until_updates=None, rng=rng)
    env = VectorArena(k, seed=3)
    env.reset(seed=3)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=0)
    guide.guided[::2] = False  # half of the arenas act as the policy says
    done = np.zeros(k, bool)
    success = np.zeros(k, bool)
    for _ in range(world.MAX_EPISODE_STEPS):
        policy_actions = np.full(k, world.BACKWARD)
        actions = guide.override(policy_actions, env.poses()[0])
        assert (actions[~guide.guided] == world.BACKWARD).all()
        _, _, term, trunc, info = env.step(actions)
        guide.observe(actions, info["collision"])
        success |= np.asarray(info["success"]) & ~done
        ended = np.asarray(term) | np.asarray(trunc)
        done |= ended
        guide.guided[ended] = False  # stop guiding an arena once its first episode ended
        if done.all():
            break
    # the scripted controller (true poses) fetches the can in the guided arenas
    assert success[1::2].mean() >= 0.85
    assert not success[::2].any()  # backing up forever never grips


def test_guidance_stops_after_its_last_update_and_counts_its_share() -> None:
    guide = Guide(8, episode_p=1.0, epsilon=0.1, until_updates=100, rng=np.random.default_rng(0))
    env = VectorArena(8, seed=0)
    env.reset(seed=0)
    guide.new_episodes(np.arange(8), *env.poses(), learner_step=50)
    assert guide.guided.all() and guide.share() == 1.0
    guide.new_episodes(np.arange(8), *env.poses(), learner_step=100)
    assert not guide.guided.any() and guide.share() == pytest.approx(0.5)
    with pytest.raises(ValueError, match="probability"):
        Guide(2, episode_p=1.5, epsilon=0.1, until_updates=None, rng=np.random.default_rng(0))
