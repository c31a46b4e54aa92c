"""The plant's real-time captures stay on the 100 ms grid across episodes (fusionrl.robot.plant)."""

from __future__ import annotations

import math

from fusionrl.robot.plant import first_grid_tick

TICK = 0.1


def test_an_episode_after_a_slow_reset_starts_on_the_next_grid_point() -> None:
    # the last episode's final step was at tick 100 (10.0 s); its reset ended 65 ms later: a
    # capture at once (10.065 s) would round to tick 101, as would the one at 10.1 s
    tick = first_grid_tick(100, 10.065, TICK)
    assert tick == 101 and tick * TICK > 10.065
    assert math.isclose(tick * TICK, 10.1)


def test_a_tick_still_ahead_is_kept() -> None:
    assert first_grid_tick(205, 20.42, TICK) == 205  # 20.5 s has not come yet
    assert first_grid_tick(205, 20.51, TICK) == 206  # past it: the next one
