"""The world's rules and numbers: kinematics, grip spot, the reward's scale, the step sizes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusionrl.arena import world
from fusionrl.arena.vector_backend import VectorBackend


def test_action_names_and_counts() -> None:
    assert world.ACTIONS == (
        "forward",
        "backward",
        "left",
        "right",
        "rotate_cw",
        "rotate_ccw",
        "grip",
    )
    assert (world.NUM_ACTIONS, world.NUM_SENSORS, world.NUM_BEAMS) == (7, 3, 128)


def test_actions_move_in_the_body_frame() -> None:
    yaw = 0.7
    robot = np.tile([0.1, -0.2, yaw], (7, 1))
    out = world.apply_actions(robot, np.arange(7))
    step = world.TRANSLATION_STEP_M
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    left = np.array([-math.sin(yaw), math.cos(yaw)])
    np.testing.assert_allclose(out[0, :2] - robot[0, :2], step * heading, atol=1e-12)
    np.testing.assert_allclose(out[1, :2] - robot[0, :2], -step * heading, atol=1e-12)
    np.testing.assert_allclose(out[2, :2] - robot[0, :2], step * left, atol=1e-12)
    np.testing.assert_allclose(out[3, :2] - robot[0, :2], -step * left, atol=1e-12)
    assert out[4, 2] == pytest.approx(yaw - world.ROTATION_STEP_RAD)  # clockwise: yaw falls
    assert out[5, 2] == pytest.approx(yaw + world.ROTATION_STEP_RAD)
    np.testing.assert_allclose(out[6], robot[0], atol=1e-12)
    np.testing.assert_array_equal(out[4:6, :2], robot[4:6, :2])  # rotations turn on the spot


def test_step_sizes_within_the_base_speeds() -> None:
    assert world.TRANSLATION_STEP_M / world.STEP_S <= world.TOP_SPEED_M_S
    # The translation lattice guarantees a pose within the grip tolerance.
    assert world.TRANSLATION_STEP_M / math.sqrt(2) < world.DEFAULT_GRIP_TOLERANCE_M
    # Worst case: a half turn, then the arena's diagonal, with 25 % of the steps to spare.
    half_turn = math.ceil(math.pi / world.ROTATION_STEP_RAD)
    diagonal = math.hypot(world.ARENA_LENGTH_M, world.ARENA_WIDTH_M)
    assert half_turn + math.ceil(diagonal / world.TRANSLATION_STEP_M) <= 0.75 * 100


def test_grip_spot_is_in_front_of_the_base() -> None:
    robot = np.array([[0.2, 0.3, math.pi / 2]])
    np.testing.assert_allclose(world.grip_spots(robot), [[0.2, 0.3 + world.GRIP_OFFSET_M]])
    # The can at the spot clears the front face and the lidar reads it above its minimum range.
    gap = world.GRIP_OFFSET_M - world.CAN_RADIUS_M - world.ROBOT_LIDAR_OFFSET_M
    assert world.MIN_RANGE_M < gap < 0.05


def test_max_distance_is_the_largest_the_arena_allows() -> None:
    """Brute force over yaw: robot pressed into each corner, can in each corner."""
    hx, hy, r = world.HALF_X, world.HALF_Y, world.CAN_RADIUS_M
    psi = np.linspace(-math.pi, math.pi, 200_001)
    c, s = np.cos(psi), np.sin(psi)
    ex = world.ROBOT_HALF_LENGTH * np.abs(c) + world.ROBOT_HALF_WIDTH * np.abs(s)
    ey = world.ROBOT_HALF_LENGTH * np.abs(s) + world.ROBOT_HALF_WIDTH * np.abs(c)
    best = 0.0
    for sx in (-1, 1):
        for sy in (-1, 1):
            gx = sx * (hx - ex) + world.GRIP_OFFSET_M * c
            gy = sy * (hy - ey) + world.GRIP_OFFSET_M * s
            for cx in (-1, 1):
                for cy in (-1, 1):
                    best = max(best, float(np.hypot(cx * (hx - r) - gx, cy * (hy - r) - gy).max()))
    assert best == pytest.approx(world.MAX_DISTANCE_M, abs=1e-6)
    assert abs(world.MAX_DISTANCE_M - 3.1588) < 1e-4
    # The extreme is reachable: a valid, collision-free state in the corners without sensors.
    robot, can = extreme_state()
    assert not VectorBackend().collides(robot, can)[0]
    assert world.can_distances(robot, can)[0] == pytest.approx(world.MAX_DISTANCE_M)


def extreme_state() -> tuple[np.ndarray, np.ndarray]:
    """Robot in the (-x,+y) corner facing -x; can in the (+x,-y) corner: reward -1."""
    robot = np.array(
        [[-world.HALF_X + world.ROBOT_HALF_LENGTH, world.HALF_Y - world.ROBOT_HALF_WIDTH, math.pi]]
    )
    can = np.array([[world.HALF_X - world.CAN_RADIUS_M, -world.HALF_Y + world.CAN_RADIUS_M]])
    return robot, can


def test_distance_reward_scale() -> None:
    assert world.distance_rewards(np.array([0.0]))[0] == 0.0
    assert world.distance_rewards(np.array([world.MAX_DISTANCE_M]))[0] == pytest.approx(-1.0)
    assert world.distance_rewards(np.array([world.MAX_DISTANCE_M / 2]))[0] == pytest.approx(-0.5)


def test_beams_ordered_right_to_left_symmetric() -> None:
    a = world.BEAM_ANGLES_RAD
    assert np.all(np.diff(a) > 0)
    np.testing.assert_allclose(a, -a[::-1])
    assert a[0] > -math.pi / 2 and a[-1] < math.pi / 2


def test_readings_zero_outside_the_range() -> None:
    t = np.array([0.0, 0.019, 0.02, 1.0, 5.6, 5.61, np.inf])
    np.testing.assert_array_equal(
        world.ranges_to_readings(t), np.array([0, 0, 0.02, 1.0, 5.6, 0, 0], dtype=np.float32)
    )
