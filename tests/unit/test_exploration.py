"""Exploration: the Sec. V annealing 1 -> 0.1 by learner step, Ape-X epsilons, epsilon-greedy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusionrl.actors.exploration import (
    EpsilonSchedule,
    annealed_epsilon,
    apex_epsilon,
    epsilon_greedy,
    schedule_from_config,
)
from fusionrl.core.config import ActorConfig


def test_annealing_starts_at_one_and_floors_at_end() -> None:
    assert annealed_epsilon(0, start=1.0, end=0.1, decay_updates=1000) == 1.0
    assert annealed_epsilon(1000, start=1.0, end=0.1, decay_updates=1000) == pytest.approx(
        math.exp(-1)
    )
    # exp(-t/d) falls below 0.1 at t = d ln 10; the floor holds from there on.
    assert annealed_epsilon(10_000, start=1.0, end=0.1, decay_updates=1000) == 0.1


def test_annealing_is_monotone_in_learner_step() -> None:
    values = [
        annealed_epsilon(t, start=1.0, end=0.1, decay_updates=500) for t in range(0, 5000, 50)
    ]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="decay_updates"):
        annealed_epsilon(1, start=1.0, end=0.1, decay_updates=0)
    with pytest.raises(ValueError, match="learner_step"):
        annealed_epsilon(-1, start=1.0, end=0.1, decay_updates=10)
    with pytest.raises(ValueError, match="num_actors"):
        apex_epsilon(0, 0)
    with pytest.raises(ValueError, match="epsilon"):
        epsilon_greedy(np.zeros((2, 7)), 1.5, np.random.default_rng(0), num_actions=7)
    with pytest.raises(ValueError, match="shape"):
        epsilon_greedy(np.zeros((2, 5)), 0.5, np.random.default_rng(0), num_actions=7)


def test_apex_epsilons_span_point_four_to_point_four_pow_eight() -> None:
    eps = [apex_epsilon(i, 8) for i in range(8)]
    assert eps[0] == pytest.approx(0.4)
    assert eps[-1] == pytest.approx(0.4**8)
    assert all(a > b for a, b in zip(eps, eps[1:], strict=False))
    assert apex_epsilon(0, 1) == pytest.approx(0.4)
    assert apex_epsilon(9, 8) == apex_epsilon(1, 8)  # index wraps modulo N


def test_schedule_from_config_modes() -> None:
    annealed = schedule_from_config(ActorConfig(epsilon_decay_updates=10.0), actor_index=3)
    assert annealed(0) == 1.0 and annealed(10_000) == 0.1
    greedy = schedule_from_config(ActorConfig(policy="greedy", greedy_epsilon=0.05), actor_index=0)
    assert greedy(0) == 0.05 and greedy(10**9) == 0.05
    apex = schedule_from_config(ActorConfig(apex_epsilons=True, apex_num_actors=4), actor_index=3)
    assert apex(0) == pytest.approx(0.4**8) and apex(10**6) == pytest.approx(0.4**8)
    assert EpsilonSchedule(fixed=0.3)(123) == 0.3


def test_epsilon_greedy_extremes_and_rate() -> None:
    rng = np.random.default_rng(0)
    q = np.zeros((4000, 7))
    q[:, 3] = 1.0
    assert (epsilon_greedy(q, 0.0, rng, num_actions=7) == 3).all()
    explore = epsilon_greedy(q, 1.0, rng, num_actions=7)
    # With epsilon 1 every action is uniform: about 1/7 of them are still 3.
    assert abs((explore == 3).mean() - 1 / 7) < 0.03
    half = epsilon_greedy(q, 0.5, rng, num_actions=7)
    # P(action != 3) = 0.5 * 6/7.
    assert abs((half != 3).mean() - 0.5 * 6 / 7) < 0.03
    assert half.dtype == np.int64 and half.shape == (4000,)


# --- SensorHiding: which corner sensors the acting policy does not see, per episode ---


def test_sensor_hiding_never_hides_the_robot_lidar_and_hides_corners_at_rate_p() -> None:
    from fusionrl.actors.exploration import SensorHiding

    hiding = SensorHiding(4000, p=0.5, rng=np.random.default_rng(0))
    assert hiding.shown[:, 0].all()
    hidden = ~hiding.shown[:, 1:]
    assert abs(hidden.mean() - 0.5) < 0.03
    # each corner drawn on its own: both hidden (robot alone) about a quarter of the episodes
    assert abs(hidden.all(axis=1).mean() - 0.25) < 0.03


def test_sensor_hiding_masks_only_what_the_policy_sees_and_keeps_it_for_the_episode() -> None:
    from fusionrl.actors.exploration import SensorHiding

    hiding = SensorHiding(64, p=0.5, rng=np.random.default_rng(1))
    shown = hiding.shown.copy()
    present = np.ones((64, 3), dtype=bool)
    present[::2, 2] = False  # a sensor the arena itself lost stays lost
    seen = hiding.apply(present)
    assert np.array_equal(seen, present & shown)
    assert present.all(axis=0)[0] and not present[0, 2]  # the input is not modified
    # no episode ended: the same mask at the next step
    hiding.new_episodes(np.array([], dtype=np.int64))
    assert np.array_equal(hiding.shown, shown)
    # only the ended arenas draw again
    for _ in range(20):
        hiding.new_episodes(np.array([3, 7]))
    keep = np.setdiff1d(np.arange(64), [3, 7])
    assert np.array_equal(hiding.shown[keep], shown[keep])


def test_sensor_hiding_off_shows_everything_and_draws_nothing() -> None:
    from fusionrl.actors.exploration import SensorHiding

    rng = np.random.default_rng(5)
    hiding = SensorHiding(8, p=0.0, rng=rng)
    hiding.new_episodes(np.arange(8))
    assert not hiding.enabled and hiding.shown.all()
    assert rng.random() == np.random.default_rng(5).random()  # the actor's stream is untouched
    with pytest.raises(ValueError, match="p must be in"):
        SensorHiding(8, p=1.5, rng=rng)
