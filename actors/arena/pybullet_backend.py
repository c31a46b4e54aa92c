"""The reference backend: the arena built in pybullet, rays by ``rayTestBatch``, collisions by
``getClosestPoints``.

One DIRECT client per backend (so per env). The scene is 3-D: walls 0.3 m high, the base a
0.58 x 0.38 x 0.14 m box, the can a 0.12 m cylinder, the housings 0.1 m cylinders, the scan plane
at 0.07 m. Bodies carry collision filter groups so each sensor's rays skip what that sensor cannot
see (the robot's lidar skips the robot; a corner lidar skips its own housing, from inside which its
rays start anyway).

The corner lidars do not move, so their rays against the fixed scene (walls and the other housing)
are cast once with pybullet at construction; per step only the beams pointing at the can's or the
base's bounding circle are cast, against those two, and the nearer hit kept. The robot's 128 rays
are cast against everything but the robot.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from actors.arena import world
from actors.arena.world import BoolArray, FloatArray

# Collision filter groups; rays name the groups they may hit. _WALL_BOXES is collision-only.
_WALLS, _ROBOT, _CAN, _HOUSING_1, _HOUSING_2, _WALL_BOXES = 1, 2, 4, 8, 16, 32
_ALL = _WALLS | _ROBOT | _CAN | _HOUSING_1 | _HOUSING_2 | _WALL_BOXES
_WALL_THICKNESS_M = 1.0  # thick: a pose far outside the arena still overlaps a wall box
_ROBOT_BOUND_M = math.hypot(world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH)
_BEAM_MARGIN_RAD = world.FOV_RAD / world.NUM_BEAMS / 2
_CORNER_POSES = [tuple(float(v) for v in pose) for pose in world.CORNER_SENSOR_POSES]


class PybulletBackend:
    """The :class:`actors.arena.world.Backend` on a pybullet DIRECT client."""

    def __init__(self) -> None:
        import pybullet as p

        self._p = p
        self._cid = p.connect(p.DIRECT)
        self._bodies: dict[str, int] = {}
        try:
            self._build()
        except Exception:
            p.disconnect(self._cid)
            raise

    # --- the scene ---------------------------------------------------------------------
    def _shape(self, kind: int, **kw: Any) -> int:
        return int(self._p.createCollisionShape(kind, physicsClientId=self._cid, **kw))

    def _body(self, shape: int, pos: tuple[float, float, float], group: int) -> int:
        p = self._p
        body = int(p.createMultiBody(0, shape, basePosition=pos, physicsClientId=self._cid))
        p.setCollisionFilterGroupMask(body, -1, group, _ALL, physicsClientId=self._cid)
        return body

    def _build(self) -> None:
        p = self._p
        hx, hy, th, hz = world.HALF_X, world.HALF_Y, _WALL_THICKNESS_M / 2, world.WALL_HEIGHT_M / 2
        # The walls twice: for rays, the four inner faces as one triangle mesh (exact, and a
        # ray-triangle test is about half the cost of pybullet's convex cast against a box, which
        # every beam pays); for collisions, four thick convex boxes whose inner faces are the same
        # rectangle |x| = 1.35, |y| = 0.9 (a box also catches a pose wholly outside the arena).
        zt = world.WALL_HEIGHT_M
        corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        vertices = [[x, y, z] for x, y in corners for z in (0.0, zt)]
        indices: list[int] = []
        for i in range(4):
            a, b = 2 * i, 2 * ((i + 1) % 4)
            indices += [a, b, b + 1, a, b + 1, a + 1]
        faces = self._shape(
            p.GEOM_MESH, vertices=vertices, indices=indices, flags=p.GEOM_FORCE_CONCAVE_TRIMESH
        )
        self._wall_faces = self._body(faces, (0.0, 0.0, 0.0), _WALLS)
        x_wall = self._shape(p.GEOM_BOX, halfExtents=[th, hy + 2 * th, hz])
        y_wall = self._shape(p.GEOM_BOX, halfExtents=[hx + 2 * th, th, hz])
        self._walls = [
            self._body(x_wall, (hx + th, 0.0, hz), _WALL_BOXES),
            self._body(x_wall, (-hx - th, 0.0, hz), _WALL_BOXES),
            self._body(y_wall, (0.0, hy + th, hz), _WALL_BOXES),
            self._body(y_wall, (0.0, -hy - th, hz), _WALL_BOXES),
        ]
        housing = self._shape(p.GEOM_CYLINDER, radius=world.HOUSING_RADIUS_M, height=0.1)
        self._housings = [
            self._body(housing, (float(c[0]), float(c[1]), 0.05), g)
            for c, g in zip(world.HOUSING_CENTRES, (_HOUSING_1, _HOUSING_2), strict=True)
        ]
        base = self._shape(
            p.GEOM_BOX,
            halfExtents=[world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH, world.ROBOT_HEIGHT_M / 2],
        )
        self._robot = self._body(base, (0.0, 0.0, world.ROBOT_HEIGHT_M / 2), _ROBOT)
        can = self._shape(p.GEOM_CYLINDER, radius=world.CAN_RADIUS_M, height=world.CAN_HEIGHT_M)
        self._can = self._body(can, (0.0, 0.0, world.CAN_HEIGHT_M / 2), _CAN)
        self._fixed = [*self._walls, *self._housings]

        # Corner rays, fixed: from/to in 3-D at the scan height, 5.6 m long.
        z = world.SCAN_HEIGHT_M
        poses = world.CORNER_SENSOR_POSES
        ang = poses[:, 2:3] + world.BEAM_ANGLES_RAD  # (2,128)
        frm = np.zeros((2, world.NUM_BEAMS, 3))
        frm[..., 0] = poses[:, 0:1]
        frm[..., 1] = poses[:, 1:2]
        frm[..., 2] = z
        to = frm.copy()
        to[..., 0] += world.MAX_RANGE_M * np.cos(ang)
        to[..., 1] += world.MAX_RANGE_M * np.sin(ang)
        self._corner_from = frm.reshape(-1, 3)
        self._corner_to = to.reshape(-1, 3)
        # Park the robot and the can far outside so the fixed scene is cast alone.
        self._place(np.array([[50.0, 50.0, 0.0]]), np.array([[60.0, 60.0]]), 0)
        static = np.empty((2, world.NUM_BEAMS))
        for i, other in ((0, _HOUSING_2), (1, _HOUSING_1)):
            static[i] = self._cast(frm[i], to[i], _WALLS | other)
        self._corner_static = static
        self._beam_cos = np.cos(world.BEAM_ANGLES_RAD)
        self._beam_sin = np.sin(world.BEAM_ANGLES_RAD)
        self._robot_from = np.full((world.NUM_BEAMS, 3), z)
        self._robot_to = np.full((world.NUM_BEAMS, 3), z)

    def _place(self, robot: FloatArray, can: FloatArray, i: int) -> None:
        p, cid = self._p, self._cid
        x, y, yaw = robot[i]
        quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        p.resetBasePositionAndOrientation(
            self._robot, (x, y, world.ROBOT_HEIGHT_M / 2), quat, physicsClientId=cid
        )
        p.resetBasePositionAndOrientation(
            self._can, (can[i, 0], can[i, 1], world.CAN_HEIGHT_M / 2), (0, 0, 0, 1),
            physicsClientId=cid,
        )

    def _cast(self, frm: FloatArray, to: FloatArray, mask: int) -> FloatArray:
        hits = self._p.rayTestBatch(
            frm, to, collisionFilterMask=mask, physicsClientId=self._cid
        )
        t = np.array([h[2] if h[0] >= 0 else math.inf for h in hits]) * world.MAX_RANGE_M
        return t

    # --- the Backend protocol ----------------------------------------------------------
    def scan(self, robot: FloatArray, can: FloatArray) -> FloatArray:
        k = robot.shape[0]
        out = np.empty((k, world.NUM_SENSORS, world.NUM_BEAMS))
        n = world.NUM_BEAMS
        for i in range(k):
            self._place(robot, can, i)
            x, y, yaw = robot[i]
            c, s = math.cos(yaw), math.sin(yaw)
            ox = x + world.ROBOT_LIDAR_OFFSET_M * c
            oy = y + world.ROBOT_LIDAR_OFFSET_M * s
            frm, to = self._robot_from, self._robot_to
            frm[:, 0] = ox
            frm[:, 1] = oy
            # beam direction = R(yaw) (cos a, sin a)
            to[:, 0] = ox + world.MAX_RANGE_M * (c * self._beam_cos - s * self._beam_sin)
            to[:, 1] = oy + world.MAX_RANGE_M * (s * self._beam_cos + c * self._beam_sin)
            out[i, 0] = self._cast(frm, to, _WALLS | _CAN | _HOUSING_1 | _HOUSING_2)
            out[i, 1:] = self._corner_static
            sel = self._corner_beams_towards(robot[i], can[i])
            if sel.any():
                moving = self._cast(self._corner_from[sel], self._corner_to[sel], _ROBOT | _CAN)
                flat = out[i, 1:].reshape(-1)
                flat[sel] = np.minimum(flat[sel], moving)
                out[i, 1:] = flat.reshape(2, n)
        return out

    def _corner_beams_towards(self, robot: FloatArray, can: FloatArray) -> BoolArray:
        """(256,) corner beams whose direction passes within the base's or the can's bounding
        circle: the only ones that can hit a moving body. A broadphase of our own, conservative
        by half a beam spacing; it spares pybullet about two thirds of the corner rays."""
        sel = np.zeros((2, world.NUM_BEAMS), dtype=bool)
        step = world.FOV_RAD / world.NUM_BEAMS
        for j, (sx, sy, heading) in enumerate(_CORNER_POSES):
            for cx, cy, radius in (
                (robot[0], robot[1], _ROBOT_BOUND_M),
                (can[0], can[1], world.CAN_RADIUS_M),
            ):
                dist = math.hypot(cx - sx, cy - sy)
                if dist <= radius:
                    sel[j] = True
                    continue
                half = math.asin(radius / dist) + _BEAM_MARGIN_RAD
                bearing = (math.atan2(cy - sy, cx - sx) - heading + math.pi) % math.tau - math.pi
                lo = max(math.ceil((bearing - half + world.FOV_RAD / 2) / step - 0.5), 0)
                hi = min(math.floor((bearing + half + world.FOV_RAD / 2) / step - 0.5), 127)
                if lo <= hi:
                    sel[j, lo : hi + 1] = True
        return sel.reshape(-1)

    def _overlaps(self, a: int, b: int) -> bool:
        pts = self._p.getClosestPoints(a, b, 0.0, physicsClientId=self._cid)
        return any(pt[8] < -world.CONTACT_TOLERANCE_M for pt in pts)

    def collides(self, robot: FloatArray, can: FloatArray) -> BoolArray:
        k = robot.shape[0]
        out = np.zeros(k, dtype=bool)
        for i in range(k):
            self._place(robot, can, i)
            out[i] = any(self._overlaps(self._robot, b) for b in (*self._fixed, self._can)) or any(
                self._overlaps(self._can, b) for b in self._fixed
            )
        return out

    def close(self) -> None:
        """Disconnect the DIRECT client (idempotent)."""
        if self._cid >= 0:
            try:
                self._p.disconnect(self._cid)
            finally:
                self._cid = -1
