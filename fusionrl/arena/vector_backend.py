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
import numpy.typing as npt

from fusionrl.arena import world
from fusionrl.arena.world import BoolArray, FloatArray

F32 = np.float32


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
    return np.asarray(np.sqrt(ex * ex + ey * ey) < r - world.CONTACT_TOLERANCE_M)


class VectorBackend:
    """The :class:`fusionrl.arena.world.Backend` in closed form: any K, no state but caches."""

    def __init__(self, *, inflate_m: float = 0.0) -> None:
        """``inflate_m`` grows every obstacle by that much (negative shrinks); 0 is the world.

        Only tests use it: at a silhouette two exact ray casters may disagree by a whole wall
        distance, so the backend test brackets pybullet's reading between scans of the scene grown
        and shrunk by 1 mm.
        """
        self._can_r = world.CAN_RADIUS_M + inflate_m
        self._housing_r = world.HOUSING_RADIUS_M + inflate_m
        self._hl = world.ROBOT_HALF_LENGTH + inflate_m
        self._hw = world.ROBOT_HALF_WIDTH + inflate_m
        self._hx = world.HALF_X - inflate_m
        self._hy = world.HALF_Y - inflate_m
        poses = world.CORNER_SENSOR_POSES  # (2,3)
        ang = poses[:, 2:3] + world.BEAM_ANGLES_RAD  # (2,128)
        self._corner_ox = np.broadcast_to(poses[:, 0:1], ang.shape).copy()
        self._corner_oy = np.broadcast_to(poses[:, 1:2], ang.shape).copy()
        self._corner_dx = np.cos(ang)
        self._corner_dy = np.sin(ang)
        static = ray_rectangle_inside(
            self._corner_ox, self._corner_oy, self._corner_dx, self._corner_dy, self._hx, self._hy
        )
        for own, other in ((0, 1), (1, 0)):
            h = world.HOUSING_CENTRES[other]
            t = ray_circle(
                self._corner_ox[own],
                self._corner_oy[own],
                self._corner_dx[own],
                self._corner_dy[own],
                h[0],
                h[1],
                self._housing_r,
            )
            static[own] = np.minimum(static[own], t)
        # Rays are cast in float32: half the memory traffic, twice the SIMD lanes (2-4x faster at
        # K = 64), and at arena distances (< 3.3 m) an error of a few micrometres.
        self._corner_static = static.astype(F32)  # (2,128): walls and the other housing
        # One origin per corner sensor, (1,2,1): the per-arena terms stay (K,2,1), not (K,2,128).
        self._corner_ox = poses[None, :, 0:1].astype(F32)
        self._corner_oy = poses[None, :, 1:2].astype(F32)
        self._corner_dx = self._corner_dx.astype(F32)
        self._corner_dy = self._corner_dy.astype(F32)
        self._beam_angles = world.BEAM_ANGLES_RAD.astype(F32)
        self._housings = [(float(h[0]), float(h[1])) for h in world.HOUSING_CENTRES]

    def scan(self, robot: FloatArray, can: FloatArray) -> npt.NDArray[np.float32]:
        k = robot.shape[0]
        robot = robot.astype(F32)
        can = can.astype(F32)
        out = np.empty((k, world.NUM_SENSORS, world.NUM_BEAMS), dtype=F32)
        # Sensor 0, the robot's lidar: walls, both housings, the can (not the robot itself).
        yaw = robot[:, 2:3]
        ox = robot[:, 0:1] + world.ROBOT_LIDAR_OFFSET_M * np.cos(yaw)
        oy = robot[:, 1:2] + world.ROBOT_LIDAR_OFFSET_M * np.sin(yaw)
        ang = yaw + self._beam_angles
        dx, dy = np.cos(ang), np.sin(ang)
        t = ray_rectangle_inside(ox, oy, dx, dy, self._hx, self._hy)
        for hx, hy in self._housings:
            t = np.minimum(t, ray_circle(ox, oy, dx, dy, hx, hy, self._housing_r))
        t = np.minimum(t, ray_circle(ox, oy, dx, dy, can[:, 0:1], can[:, 1:2], self._can_r))
        out[:, 0] = t
        # Sensors 1 and 2, the corners: the static part, the can and the base.
        cox, coy = self._corner_ox, self._corner_oy
        cdx, cdy = self._corner_dx[None], self._corner_dy[None]
        tc = ray_circle(
            cox, coy, cdx, cdy, can[:, 0, None, None], can[:, 1, None, None], self._can_r
        )
        tb = ray_oriented_box(cox, coy, cdx, cdy, robot, self._hl, self._hw)
        out[:, 1:] = np.minimum(np.minimum(tc, tb), self._corner_static[None])
        return out

    def collides(self, robot: FloatArray, can: FloatArray) -> BoolArray:
        hl, hw, r = self._hl, self._hw, self._can_r
        # A box lies inside the (convex) rectangle iff its four corners do.
        c, s = np.abs(np.cos(robot[:, 2])), np.abs(np.sin(robot[:, 2]))
        ext_x = hl * c + hw * s
        ext_y = hl * s + hw * c
        tol = world.CONTACT_TOLERANCE_M
        hx, hy = self._hx + tol, self._hy + tol
        hit = (np.abs(robot[:, 0]) + ext_x > hx) | (np.abs(robot[:, 1]) + ext_y > hy)
        hit |= (np.abs(can[:, 0]) > hx - r) | (np.abs(can[:, 1]) > hy - r)
        hit |= circles_overlap_boxes(can[:, 0], can[:, 1], r, robot, hl, hw)
        gap = self._housing_r + r
        for h in world.HOUSING_CENTRES:
            centre_x = np.full(robot.shape[0], h[0])
            centre_y = np.full(robot.shape[0], h[1])
            hit |= circles_overlap_boxes(centre_x, centre_y, self._housing_r, robot, hl, hw)
            hit |= np.hypot(can[:, 0] - h[0], can[:, 1] - h[1]) < gap - tol
        return np.asarray(hit)

    def close(self) -> None:
        """Nothing to release."""


def placement_problem(robot: FloatArray, can: FloatArray) -> str | None:
    """Why one state (robot (3,), can (2,)) is not a valid placement, or None if it is."""
    r, c = robot.reshape(1, 3), can.reshape(1, 2)
    hl, hw = world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH
    corners = world.robot_corners(r)[0]
    hx, hy = world.HALF_X + world.CONTACT_TOLERANCE_M, world.HALF_Y + world.CONTACT_TOLERANCE_M
    if (np.abs(corners[:, 0]) > hx).any() or (np.abs(corners[:, 1]) > hy).any():
        return (
            f"the base leaves the arena (|x| <= {world.HALF_X}, |y| <= {world.HALF_Y} m; "
            f"footprint {world.ROBOT_LENGTH_M} x {world.ROBOT_WIDTH_M} m)"
        )
    rad = world.CAN_RADIUS_M
    if abs(can[0]) > hx - rad or abs(can[1]) > hy - rad:
        return f"the can leaves the arena (its centre must keep {rad} m from the walls)"
    if circles_overlap_boxes(c[:, 0], c[:, 1], rad, r, hl, hw)[0]:
        return "the base overlaps the can"
    for i, h in enumerate(world.HOUSING_CENTRES, start=1):
        if circles_overlap_boxes(h[:1], h[1:], world.HOUSING_RADIUS_M, r, hl, hw)[0]:
            return f"the base overlaps corner sensor {i}'s housing at {tuple(h)}"
        if np.hypot(*(can - h)) < world.HOUSING_RADIUS_M + rad - world.CONTACT_TOLERANCE_M:
            return f"the can overlaps corner sensor {i}'s housing at {tuple(h)}"
    return None
