"""Exact analytic 2-D ray casting and collision tests, batched over K arenas with numpy.

The scan plane cuts every obstacle in the same 2-D shape at any height the plane can have, so the
3-D scene reduces exactly to: the walls (an axis-aligned rectangle seen from inside), the base (an
oriented rectangle), the can and the two sensor housings (circles). Each beam is intersected with
each shape in closed form and the nearest hit kept; no loop runs over arenas or beams.

The corner sensors do not move: their beams against the walls and the other housing are cast
once, at construction, and only the can and the base are intersected per step.
"""

from __future__ import annotations

import numpy as np

from actors.arena import world
from actors.arena.world import BoolArray, FloatArray


def ray_rectangle_inside(
    ox: FloatArray, oy: FloatArray, dx: FloatArray, dy: FloatArray, hx: float, hy: float
) -> FloatArray:
    """Distance from origins inside the rectangle |x|<=hx, |y|<=hy to its boundary along (dx,dy)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = (np.copysign(hx, dx) - ox) / dx
        ty = (np.copysign(hy, dy) - oy) / dy
    tx = np.where(np.isnan(tx), np.inf, tx)
    ty = np.where(np.isnan(ty), np.inf, ty)
    return np.asarray(np.maximum(np.minimum(tx, ty), 0.0))


def ray_circle(
    ox: FloatArray,
    oy: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    cx: FloatArray | float,
    cy: FloatArray | float,
    r: float,
) -> FloatArray:
    """Distance along unit rays to a circle's boundary, inf on a miss, 0 from inside it."""
    mx = ox - cx
    my = oy - cy
    b = mx * dx + my * dy
    c = mx * mx + my * my - r * r
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    t = np.where((disc >= 0) & (t >= 0), t, np.inf)
    return np.asarray(np.where(c < 0, 0.0, t))


def ray_oriented_box(
    ox: FloatArray,
    oy: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    box: FloatArray,
    hl: float,
    hw: float,
) -> FloatArray:
    """Distance along unit rays (K,...) to boxes (K,3: x, y, yaw; half sizes hl, hw), inf on a miss.

    The slab method in each box's frame. Origins are outside the box (a corner sensor cannot be
    inside the base: the housing keeps the base away).
    """
    shape = (box.shape[0],) + (1,) * (ox.ndim - 1)
    c = np.cos(box[:, 2]).reshape(shape)
    s = np.sin(box[:, 2]).reshape(shape)
    px = ox - box[:, 0].reshape(shape)
    py = oy - box[:, 1].reshape(shape)
    lx = c * px + s * py
    ly = -s * px + c * py
    ldx = c * dx + s * dy
    ldy = -s * dx + c * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        ix = 1.0 / ldx
        iy = 1.0 / ldy
        t1 = (-hl - lx) * ix
        t2 = (hl - lx) * ix
        t3 = (-hw - ly) * iy
        t4 = (hw - ly) * iy
    near = np.fmax(np.fmin(t1, t2), np.fmin(t3, t4))
    far = np.fmin(np.fmax(t1, t2), np.fmax(t3, t4))
    hit = (near <= far) & (near >= 0)
    return np.asarray(np.where(hit, near, np.inf))


def circles_overlap_boxes(
    cx: FloatArray, cy: FloatArray, r: float, box: FloatArray, hl: float, hw: float
) -> BoolArray:
    """(K,) True where circle k (centre cx[k], cy[k]) overlaps box k by more than touching."""
    c, s = np.cos(box[:, 2]), np.sin(box[:, 2])
    px = cx - box[:, 0]
    py = cy - box[:, 1]
    lx = c * px + s * py
    ly = -s * px + c * py
    ex = lx - np.clip(lx, -hl, hl)
    ey = ly - np.clip(ly, -hw, hw)
    return np.asarray(ex * ex + ey * ey < r * r)


class VectorBackend:
    """The :class:`actors.arena.world.Backend` in closed form: any K, no state but caches."""

    def __init__(self) -> None:
        poses = world.CORNER_SENSOR_POSES  # (2,3)
        ang = poses[:, 2:3] + world.BEAM_ANGLES_RAD  # (2,128)
        self._corner_ox = np.broadcast_to(poses[:, 0:1], ang.shape).copy()
        self._corner_oy = np.broadcast_to(poses[:, 1:2], ang.shape).copy()
        self._corner_dx = np.cos(ang)
        self._corner_dy = np.sin(ang)
        static = ray_rectangle_inside(
            self._corner_ox, self._corner_oy, self._corner_dx, self._corner_dy,
            world.HALF_X, world.HALF_Y,
        )
        for own, other in ((0, 1), (1, 0)):
            h = world.HOUSING_CENTRES[other]
            t = ray_circle(
                self._corner_ox[own], self._corner_oy[own], self._corner_dx[own],
                self._corner_dy[own], h[0], h[1], world.HOUSING_RADIUS_M,
            )
            static[own] = np.minimum(static[own], t)
        self._corner_static = static  # (2,128): walls and the other housing

    def scan(self, robot: FloatArray, can: FloatArray) -> FloatArray:
        k = robot.shape[0]
        out = np.empty((k, world.NUM_SENSORS, world.NUM_BEAMS))
        # Sensor 0, the robot's lidar: walls, both housings, the can (not the robot itself).
        yaw = robot[:, 2:3]
        ox = robot[:, 0:1] + world.ROBOT_LIDAR_OFFSET_M * np.cos(yaw)
        oy = robot[:, 1:2] + world.ROBOT_LIDAR_OFFSET_M * np.sin(yaw)
        ang = yaw + world.BEAM_ANGLES_RAD
        dx, dy = np.cos(ang), np.sin(ang)
        t = ray_rectangle_inside(ox, oy, dx, dy, world.HALF_X, world.HALF_Y)
        for h in world.HOUSING_CENTRES:
            t = np.minimum(t, ray_circle(ox, oy, dx, dy, h[0], h[1], world.HOUSING_RADIUS_M))
        t = np.minimum(
            t, ray_circle(ox, oy, dx, dy, can[:, 0:1], can[:, 1:2], world.CAN_RADIUS_M)
        )
        out[:, 0] = t
        # Sensors 1 and 2, the corners: the static part, the can and the base.
        cox, coy = self._corner_ox[None], self._corner_oy[None]
        cdx, cdy = self._corner_dx[None], self._corner_dy[None]
        tc = ray_circle(
            cox, coy, cdx, cdy, can[:, 0, None, None], can[:, 1, None, None], world.CAN_RADIUS_M
        )
        tb = ray_oriented_box(
            cox, coy, cdx, cdy, robot, world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH
        )
        out[:, 1:] = np.minimum(np.minimum(tc, tb), self._corner_static[None])
        return out

    def collides(self, robot: FloatArray, can: FloatArray) -> BoolArray:
        corners = world.robot_corners(robot)
        outside = (np.abs(corners[..., 0]) > world.HALF_X) | (
            np.abs(corners[..., 1]) > world.HALF_Y
        )
        hit = outside.any(axis=1)
        hl, hw = world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH
        hit |= circles_overlap_boxes(can[:, 0], can[:, 1], world.CAN_RADIUS_M, robot, hl, hw)
        r = world.CAN_RADIUS_M
        hit |= (np.abs(can[:, 0]) > world.HALF_X - r) | (np.abs(can[:, 1]) > world.HALF_Y - r)
        for h in world.HOUSING_CENTRES:
            hx = np.full(robot.shape[0], h[0])
            hy = np.full(robot.shape[0], h[1])
            hit |= circles_overlap_boxes(hx, hy, world.HOUSING_RADIUS_M, robot, hl, hw)
            gap = world.HOUSING_RADIUS_M + r
            hit |= (can[:, 0] - h[0]) ** 2 + (can[:, 1] - h[1]) ** 2 < gap * gap
        return np.asarray(hit)

    def close(self) -> None:
        """Nothing to release."""


def placement_problem(robot: FloatArray, can: FloatArray) -> str | None:
    """Why one state (robot (3,), can (2,)) is not a valid placement, or None if it is."""
    r, c = robot.reshape(1, 3), can.reshape(1, 2)
    hl, hw = world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH
    corners = world.robot_corners(r)[0]
    if (np.abs(corners[:, 0]) > world.HALF_X).any() or (np.abs(corners[:, 1]) > world.HALF_Y).any():
        return (
            f"the base leaves the arena (|x| <= {world.HALF_X}, |y| <= {world.HALF_Y} m; "
            f"footprint {world.ROBOT_LENGTH_M} x {world.ROBOT_WIDTH_M} m)"
        )
    rad = world.CAN_RADIUS_M
    if abs(can[0]) > world.HALF_X - rad or abs(can[1]) > world.HALF_Y - rad:
        return f"the can leaves the arena (its centre must keep {rad} m from the walls)"
    if circles_overlap_boxes(c[:, 0], c[:, 1], rad, r, hl, hw)[0]:
        return "the base overlaps the can"
    for i, h in enumerate(world.HOUSING_CENTRES, start=1):
        if circles_overlap_boxes(h[:1], h[1:], world.HOUSING_RADIUS_M, r, hl, hw)[0]:
            return f"the base overlaps corner sensor {i}'s housing at {tuple(h)}"
        if np.hypot(*(can - h)) < world.HOUSING_RADIUS_M + rad:
            return f"the can overlaps corner sensor {i}'s housing at {tuple(h)}"
    return None
