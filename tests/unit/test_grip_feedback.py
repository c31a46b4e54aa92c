"""The grip with lidar feedback (paper Sec. V-D), an arena option: the can estimated from the
robot lidar's last scan (fusionrl/arena/world.py:estimate_cans), and the grip it makes succeed."""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.arena import VectorArena, world
from fusionrl.arena.core import make_backend
from fusionrl.core.config import ArenaConfig


def _scan(robot: np.ndarray, can: np.ndarray) -> np.ndarray:
    backend = make_backend("vector")
    return world.ranges_to_readings(backend.scan(robot, can))[:, 0]


def test_the_estimate_lies_within_millimetres_of_the_can() -> None:
    rng = np.random.default_rng(0)
    errors = []
    backend = make_backend("vector")
    for _ in range(200):
        robot = np.array([[rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-3, 3)]])
        spot = world.grip_spots(robot)[0]
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(0, 0.12)
        can = np.array([[spot[0] + r * np.cos(a), spot[1] + r * np.sin(a)]])
        if backend.collides(robot, can)[0]:
            continue
        est = world.estimate_cans(robot, _scan(robot, can), 0.15)[0]
        errors.append(np.hypot(*(est - can[0])))
    e = np.asarray(errors)
    assert len(e) > 150 and np.isnan(e).sum() <= 3  # a can beside the lidar's plane: unseen
    assert np.nanmedian(e) < 0.006 and np.nanpercentile(e, 95) < 0.01


def test_nothing_within_reach_gives_no_estimate() -> None:
    robot = np.array([[0.0, 0.0, 0.0]])
    can = world.grip_spots(robot) + [[0.3, 0.3]]
    assert np.isnan(world.estimate_cans(robot, _scan(robot, can), 0.15)).all()


def _grip_once(offset: tuple[float, float], reach: float) -> bool:
    arena = VectorArena(1, config=ArenaConfig(grip_feedback_reach_m=reach), seed=0)
    robot = np.array([[0.0, 0.0, 0.0]])
    can = world.grip_spots(robot) + np.array([offset])
    arena.reset(seed=0, options={"robot": robot, "can": can})
    _, _, terminated, _, info = arena.step(np.array([world.GRIP]))
    arena.close()
    return bool(info["success"][0])


@pytest.mark.parametrize(
    ("offset", "fixed", "feedback"),
    [
        ((0.0, 0.0), True, True),  # on the spot: both grips
        ((0.0, 0.08), False, True),  # 8 cm to the side: only the grip that looks first
        ((0.09, -0.06), False, True),
        ((0.25, 0.0), False, False),  # beyond the reach: neither
    ],
)
def test_feedback_grips_where_the_fixed_grip_misses(
    offset: tuple[float, float], fixed: bool, feedback: bool
) -> None:
    assert _grip_once(offset, 0.0) is fixed
    assert _grip_once(offset, 0.15) is feedback


def test_the_option_is_off_by_default_and_bounded() -> None:
    assert ArenaConfig().grip_feedback_reach_m == 0.0
    with pytest.raises(ValueError, match="grip_feedback_reach_m"):
        ArenaConfig(grip_feedback_reach_m=0.5)
