"""The search-and-pick world, described once: geometry, sensors, actions, reward, episode rules.

Paper Sec. III and V: a 2.7 m x 1.8 m walled arena, a KUKA YouBot base with a Hokuyo
URG-04LX-UG01 at its front, a soda can, and two more Hokuyos on two nonadjacent corners. Where the
paper is silent the numbers below are our choice; ``docs/arena.md`` gives the reasons.

Frames: the world origin is the arena's centre, x along the 2.7 m side, y along the 1.8 m side,
yaw counter-clockwise from +x, metres and radians. The robot's body frame has +x forward (its
heading) and +y to its left. A sensor's beams are ordered by angle from right to left as seen by
the sensor (beam 0 is the rightmost, i.e. most clockwise).

Nothing here knows how rays are cast or collisions found: the two backends
(``pybullet_backend``, ``vector_backend``) answer those two questions for this geometry. Every
function is batched over a leading axis of K arenas and pure numpy.
"""

from __future__ import annotations

import math
from typing import Any, Final, Protocol

import numpy as np
import numpy.typing as npt

# Re-exported: the arena speaks these numbers of the task.
from fusionrl.core.spec import ACTIONS as ACTIONS
from fusionrl.core.spec import NUM_ACTIONS as NUM_ACTIONS
from fusionrl.core.spec import NUM_BEAMS as NUM_BEAMS
from fusionrl.core.spec import NUM_SENSORS as NUM_SENSORS

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

# --- the arena (paper Sec. III) -----------------------------------------------------------------
ARENA_LENGTH_M: Final = 2.7  # along x
ARENA_WIDTH_M: Final = 1.8  # along y
HALF_X: Final = ARENA_LENGTH_M / 2
HALF_Y: Final = ARENA_WIDTH_M / 2
WALL_HEIGHT_M: Final = 0.3

# --- the robot: a YouBot base, 0.58 x 0.38 x 0.14 m, length along its heading ---------------------
ROBOT_LENGTH_M: Final = 0.58
ROBOT_WIDTH_M: Final = 0.38
ROBOT_HEIGHT_M: Final = 0.14
ROBOT_HALF_LENGTH: Final = ROBOT_LENGTH_M / 2
ROBOT_HALF_WIDTH: Final = ROBOT_WIDTH_M / 2
TOP_SPEED_M_S: Final = 0.8  # YouBot data sheet

# --- the can: a 33 cl soda can --------------------------------------------------------------------
CAN_RADIUS_M: Final = 0.033
CAN_HEIGHT_M: Final = 0.12

# --- the lidars: Hokuyo URG-04LX-UG01 as configured in the paper (Sec. III, V) --------------------
# NUM_SENSORS (0 = robot, 1 = corner 1, 2 = corner 2) and NUM_BEAMS: fusionrl.core.spec
FOV_RAD: Final = math.pi  # 180 degrees
MIN_RANGE_M: Final = 0.02
MAX_RANGE_M: Final = 5.6
NO_ECHO: Final = 0.0  # a reading of 0 where there is no echo or the hit is out of range
# One scan plane for all three sensors, 7 cm above the floor: it cuts the can (0-0.12 m) and the
# base (0-0.14 m), so corner lidars see both.
SCAN_HEIGHT_M: Final = 0.07
# Beam i looks at -FOV/2 + (i + 0.5) * FOV/NUM_BEAMS in the sensor frame: 128 equal bins, so no
# beam runs exactly along a corner's walls (the two centre beams are at -/+0.70 degrees).
BEAM_ANGLES_RAD: Final = -FOV_RAD / 2 + (np.arange(NUM_BEAMS) + 0.5) * (FOV_RAD / NUM_BEAMS)
# The robot's lidar sits at the centre of the base's front face, looking along the heading.
ROBOT_LIDAR_OFFSET_M: Final = ROBOT_HALF_LENGTH
# Corner lidars: on the diagonal (-x,-y) and (+x,+y), optical centre 5 cm from each wall, looking
# along the corner's bisector into the arena. A 180 degree sensor in a 90 degree corner sees its
# two walls for |beam angle| > 45 degrees; the 64 beams in between cover the arena.
CORNER_INSET_M: Final = 0.05
CORNER_SENSOR_POSES: Final = np.array(
    [
        [-HALF_X + CORNER_INSET_M, -HALF_Y + CORNER_INSET_M, math.pi / 4],
        [HALF_X - CORNER_INSET_M, HALF_Y - CORNER_INSET_M, -3 * math.pi / 4],
    ]
)
# The corner sensors' housings (50 x 50 mm) are obstacles, modelled as circles, so the robot
# cannot drive over a sensor; the robot's lidar and the other corner lidar see them.
HOUSING_RADIUS_M: Final = 0.035
HOUSING_CENTRES: Final = CORNER_SENSOR_POSES[:, :2].copy()

# --- actions and the step (paper Sec. IV-V) -------------------------------------------------
# ACTIONS and NUM_ACTIONS: fusionrl.core.spec (the networks' output order)
FORWARD, BACKWARD, LEFT, RIGHT, ROTATE_CW, ROTATE_CCW, GRIP = range(NUM_ACTIONS)
STEP_S: Final = 0.1  # Sec. V: "The simulator steps at 100ms", the lidar's update rate
# 0.6 m/s of the 0.8 m/s top speed: the translation lattice then puts the can within
# 0.06 / sqrt(2) = 4.2 cm of the grip spot, inside the grip tolerance, and 100 steps still cross
# the arena (docs/arena.md works out the worst case).
TRANSLATION_STEP_M: Final = 0.06
ROTATION_STEP_RAD: Final = math.radians(10.0)  # 1.75 rad/s; a half turn in 18 steps
# Per action: (forward, left) displacement in the body frame, and yaw change.
_ACTION_TABLE: Final = np.array(
    [
        [TRANSLATION_STEP_M, 0.0, 0.0],
        [-TRANSLATION_STEP_M, 0.0, 0.0],
        [0.0, TRANSLATION_STEP_M, 0.0],
        [0.0, -TRANSLATION_STEP_M, 0.0],
        [0.0, 0.0, -ROTATION_STEP_RAD],
        [0.0, 0.0, ROTATION_STEP_RAD],
        [0.0, 0.0, 0.0],
    ]
)

# --- grip and reward (paper Sec. V) ---------------------------------------------------------
# The grip spot: where the hard-coded grip picks the can, on the heading 0.36 m from the base's
# centre, i.e. the can's surface 3.7 cm in front of the front face (the lidar reads 3.7 cm there).
GRIP_OFFSET_M: Final = 0.36
DEFAULT_GRIP_TOLERANCE_M: Final = 0.05
# Random starts keep the can's centre 10 cm from every wall. Deep in a corner no pose grips it:
# with the can a from both walls, the base's front corners need a >= 8.5 cm (at a 45 degree
# approach), so a start there could not be solved, while the paper (Sec. V) says 100 steps fetch
# the can from any start. Explicit placements may put the can anywhere it fits.
CAN_SPAWN_MARGIN_M: Final = 0.10
# Touching is not overlapping: an overlap must exceed 1 nm, far above float noise (pybullet reports
# -5e-17 m for a base flush with a wall) and far below anything a 6 cm step can land on.
CONTACT_TOLERANCE_M: Final = 1e-9
MAX_EPISODE_STEPS: Final = 100  # Sec. V: "Every roll-out is capped at 100 simulation steps"
COLLISION_REWARD: Final = -1.0  # Sec. V: "A fixed reward of -1 is given when the robot collides"
FAILED_GRIP_REWARD: Final = -1.0
# The largest can-to-grip-spot distance the arena allows (reward -1 there, Sec. V): the robot in a
# corner without a sensor, pressed against both walls and facing the near short wall, so the grip
# spot lies 7 cm beyond that wall, and the can in the diagonally opposite corner. A brute-force
# search over yaw in tests/unit/test_arena_world.py confirms no pose does worse.
MAX_DISTANCE_M: Final = math.hypot(
    ARENA_LENGTH_M - ROBOT_HALF_LENGTH - CAN_RADIUS_M + GRIP_OFFSET_M,
    ARENA_WIDTH_M - ROBOT_HALF_WIDTH - CAN_RADIUS_M,
)  # = 3.1588 m


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Angles into [-pi, pi)."""
    return np.asarray((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi, dtype=np.float64)


def apply_actions(robot: FloatArray, actions: IntArray) -> FloatArray:
    """The pose each action would reach, (K,3) from (K,3) and (K,): not yet checked for collision.

    Translations are in the body frame at the current heading; rotations turn about the base's
    centre. Grip leaves the pose as it is.
    """
    d = _ACTION_TABLE[actions]
    c, s = np.cos(robot[:, 2]), np.sin(robot[:, 2])
    out = np.empty_like(robot)
    out[:, 0] = robot[:, 0] + c * d[:, 0] - s * d[:, 1]
    out[:, 1] = robot[:, 1] + s * d[:, 0] + c * d[:, 1]
    out[:, 2] = wrap_angle(robot[:, 2] + d[:, 2])
    return out


def grip_spots(robot: FloatArray) -> FloatArray:
    """(K,2) world position of each robot's grip spot."""
    yaw = robot[:, 2]
    return np.stack(
        [robot[:, 0] + GRIP_OFFSET_M * np.cos(yaw), robot[:, 1] + GRIP_OFFSET_M * np.sin(yaw)],
        axis=1,
    )


def can_in_robot_frame(robot: FloatArray, can: FloatArray) -> FloatArray:
    """(K,2) the can's centre in each robot's frame, metres: x ahead, y to the left (the
    simulator's privileged view, for a training-only auxiliary loss; a policy never sees it)."""
    dx, dy = can[:, 0] - robot[:, 0], can[:, 1] - robot[:, 1]
    c, s = np.cos(robot[:, 2]), np.sin(robot[:, 2])
    return np.stack((c * dx + s * dy, -s * dx + c * dy), axis=1)


def can_distances(robot: FloatArray, can: FloatArray) -> FloatArray:
    """(K,) distance from the can's centre to the grip spot, metres."""
    g = grip_spots(robot)
    return np.asarray(np.hypot(can[:, 0] - g[:, 0], can[:, 1] - g[:, 1]))


def estimate_cans(
    robot: FloatArray, readings: npt.NDArray[np.floating[Any]], reach_m: float
) -> FloatArray:
    """(K,2) the can's centre as the robot's own lidar sees it near the grip spot, NaN where it
    sees nothing within ``reach_m`` of the spot (the grip with lidar feedback, paper Sec. V-D).

    ``readings``: (K,128) the robot lidar's last readings (NO_ECHO where none). The hit nearest
    the grip spot and the hits within a can's diameter of it are the can's visible arc; the
    centre lies CAN_RADIUS_M behind that arc's centroid, away from the lidar: a lidar this close
    sees the can's front, a narrower arc than a half circle, whose centroid lies near the
    surface (with 2/pi x CAN_RADIUS_M, the half circle's, the error was 8 mm median against 4 mm;
    tests/unit/test_grip_feedback.py). A wall within reach yields an estimate off the can, and
    the grip fails.
    """
    k = robot.shape[0]
    pose = sensor_poses(robot)[:, 0]  # (K,3) the robot lidar
    r = np.asarray(readings, dtype=np.float64)
    ang = pose[:, 2:3] + BEAM_ANGLES_RAD[None, :]
    px = pose[:, 0:1] + r * np.cos(ang)
    py = pose[:, 1:2] + r * np.sin(ang)
    spot = grip_spots(robot)
    d_spot = np.hypot(px - spot[:, 0:1], py - spot[:, 1:2])
    d_spot[r <= NO_ECHO] = np.inf
    out = np.full((k, 2), np.nan)
    for i in range(k):
        j = int(np.argmin(d_spot[i]))
        if not np.isfinite(d_spot[i, j]) or d_spot[i, j] > reach_m + CAN_RADIUS_M:
            continue
        arc = (np.hypot(px[i] - px[i, j], py[i] - py[i, j]) <= 2 * CAN_RADIUS_M) & (r[i] > NO_ECHO)
        cx, cy = float(px[i, arc].mean()), float(py[i, arc].mean())
        away = np.array([cx - pose[i, 0], cy - pose[i, 1]])
        away /= max(float(np.hypot(*away)), 1e-9)
        out[i] = (cx, cy) + away * CAN_RADIUS_M
    return out


def distance_rewards(distance: FloatArray) -> FloatArray:
    """Sec. V: the normalised negative distance, -1 at MAX_DISTANCE_M and 0 at the grip spot."""
    return np.asarray(-np.minimum(distance / MAX_DISTANCE_M, 1.0))


def sensor_poses(robot: FloatArray) -> FloatArray:
    """(K,3,3) pose (x, y, heading) of sensors 0 (robot), 1 and 2 (corners) in each arena."""
    k = robot.shape[0]
    out = np.empty((k, NUM_SENSORS, 3))
    c, s = np.cos(robot[:, 2]), np.sin(robot[:, 2])
    out[:, 0, 0] = robot[:, 0] + ROBOT_LIDAR_OFFSET_M * c
    out[:, 0, 1] = robot[:, 1] + ROBOT_LIDAR_OFFSET_M * s
    out[:, 0, 2] = robot[:, 2]
    out[:, 1:, :] = CORNER_SENSOR_POSES
    return out


def robot_corners(robot: FloatArray) -> FloatArray:
    """(K,4,2) corners of each base's footprint: front-left, front-right, back-right, back-left."""
    local = np.array(
        [
            [ROBOT_HALF_LENGTH, ROBOT_HALF_WIDTH],
            [ROBOT_HALF_LENGTH, -ROBOT_HALF_WIDTH],
            [-ROBOT_HALF_LENGTH, -ROBOT_HALF_WIDTH],
            [-ROBOT_HALF_LENGTH, ROBOT_HALF_WIDTH],
        ]
    )
    c, s = np.cos(robot[:, 2])[:, None], np.sin(robot[:, 2])[:, None]
    x = robot[:, 0:1] + c * local[:, 0] - s * local[:, 1]
    y = robot[:, 1:2] + s * local[:, 0] + c * local[:, 1]
    return np.stack([x, y], axis=2)


def ranges_to_readings(t: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
    """Raw hit distances (inf where no hit) to sensor readings: 0 outside [0.02, 5.6] m."""
    ok = (t >= MIN_RANGE_M) & (t <= MAX_RANGE_M)
    return np.where(ok, t, NO_ECHO).astype(np.float32, copy=False)


def sample_uniform_states(rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray]:
    """n candidate (robot, can) states drawn uniformly; callers reject collisions.

    The robot's centre anywhere its narrow side fits, any yaw; the can's centre at least
    CAN_SPAWN_MARGIN_M from the walls.

    The draw order (robot x, y, yaw, then can x, y, in one call each) is fixed so a seed repeats.
    """
    robot = np.empty((n, 3))
    robot[:, 0] = rng.uniform(-HALF_X + ROBOT_HALF_WIDTH, HALF_X - ROBOT_HALF_WIDTH, n)
    robot[:, 1] = rng.uniform(-HALF_Y + ROBOT_HALF_WIDTH, HALF_Y - ROBOT_HALF_WIDTH, n)
    robot[:, 2] = rng.uniform(-math.pi, math.pi, n)
    can = np.empty((n, 2))
    can[:, 0] = rng.uniform(-HALF_X + CAN_SPAWN_MARGIN_M, HALF_X - CAN_SPAWN_MARGIN_M, n)
    can[:, 1] = rng.uniform(-HALF_Y + CAN_SPAWN_MARGIN_M, HALF_Y - CAN_SPAWN_MARGIN_M, n)
    return robot, can


class Backend(Protocol):
    """The two questions a backend answers for this world, batched over K arenas."""

    def scan(self, robot: FloatArray, can: FloatArray) -> npt.NDArray[np.floating[Any]]:
        """(K,3,128) distance along each beam to the first hit, ``inf`` where nothing is hit.

        Sensor 0 (the robot's) ignores the robot itself; the corner sensors see the base. Every
        sensor ignores its own housing. :func:`ranges_to_readings` turns these into readings.
        """
        ...

    def collides(self, robot: FloatArray, can: FloatArray) -> BoolArray:
        """(K,) True where the base overlaps a wall, the can or a housing, or the can a wall or a
        housing (touching is not overlapping)."""
        ...

    def close(self) -> None:
        """Release whatever the backend holds (a pybullet client)."""
        ...
