"""The reference backend: the arena built in pybullet, rays by ``rayTestBatch``, collisions by
``getClosestPoints``.

Two DIRECT clients per backend (so per env), each holding the scene in 3-D (walls 0.3 m high, the
base a 0.58 x 0.38 x 0.14 m box, the can 0.12 m tall, the housings 0.1 m tall, the scan plane at
0.07 m):

- the **collision scene** in pybullet's convex primitives: four thick wall boxes whose inner faces
  are the rectangle |x| = 1.35, |y| = 0.9 (a box also catches a pose wholly outside the arena),
  the base a box, can and housings cylinders; an overlap is a closest-point distance below -1 nm.
- the **ray scene** in triangle meshes: the walls' four inner faces, the base a closed box mesh,
  can and housings 48-sided prisms (inscribed: at most 0.07 mm inside the circle). pybullet's ray
  cast against a convex primitive costs about twice a ray-triangle test, and a ray crossing a
  thick collision box would pay for it, hence the separate scene. Bodies carry collision filter
  groups so each sensor's rays skip what it cannot see (the robot's lidar skips the robot; a
  corner lidar skips its own housing, from inside which its rays start anyway).

The corner lidars do not move, so their rays against the fixed scene (walls and the other housing)
are cast once with pybullet at construction; per step only the beams pointing at the can's or the
base's bounding circle are cast (about 47 of 256 on average), against those two, and the nearer
hit kept. The robot's 128 rays are cast against everything but the robot.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fusionrl.arena import world
from fusionrl.arena.world import BoolArray, FloatArray

# Collision filter groups of the ray scene; each cast names the groups it may hit.
_WALLS, _ROBOT, _CAN, _HOUSING_1, _HOUSING_2 = 1, 2, 4, 8, 16
_ALL = _WALLS | _ROBOT | _CAN | _HOUSING_1 | _HOUSING_2
_WALL_THICKNESS_M = 1.0  # collision walls: thick, so a pose far outside still overlaps one
_PRISM_SIDES = 48
_ROBOT_BOUND_M = math.hypot(world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH)
_BEAM_MARGIN_RAD = world.FOV_RAD / world.NUM_BEAMS / 2
_CORNER_POSES = [tuple(float(v) for v in pose) for pose in world.CORNER_SENSOR_POSES]


def _prism(radius: float, height: float, sides: int) -> tuple[list[list[float]], list[int]]:
    """A closed mesh of a vertical prism inscribed in a cylinder, base at z = 0."""
    verts = [[0.0, 0.0, 0.0], [0.0, 0.0, height]]
    for k in range(sides):
        a = 2 * math.pi * k / sides
        verts += [[radius * math.cos(a), radius * math.sin(a), z] for z in (0.0, height)]
    idx: list[int] = []
    for k in range(sides):
        b0, t0 = 2 + 2 * k, 3 + 2 * k
        b1, t1 = 2 + 2 * ((k + 1) % sides), 3 + 2 * ((k + 1) % sides)
        idx += [b0, b1, t1, b0, t1, t0, 0, b1, b0, 1, t0, t1]
    return verts, idx


def _box_mesh(hx: float, hy: float, height: float) -> tuple[list[list[float]], list[int]]:
    """A closed box mesh centred on (0, 0), base at z = 0."""
    verts = [[sx * hx, sy * hy, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, height)]
    faces = [
        0,
        2,
        3,
        0,
        3,
        1,
        4,
        5,
        7,
        4,
        7,
        6,
        0,
        1,
        5,
        0,
        5,
        4,
        2,
        6,
        7,
        2,
        7,
        3,
        0,
        4,
        6,
        0,
        6,
        2,
        1,
        3,
        7,
        1,
        7,
        5,
    ]
    return verts, faces


class PybulletBackend:
    """The :class:`fusionrl.arena.world.Backend` on two pybullet DIRECT clients."""

    def __init__(self) -> None:
        import pybullet as p

        self._p = p
        self._ray_cid = p.connect(p.DIRECT)
        self._col_cid = p.connect(p.DIRECT)
        try:
            self._build_collision_scene()
            self._build_ray_scene()
        except Exception:
            self.close()
            raise

    # --- the scenes ----------------------------------------------------------------------
    def _body(self, cid: int, shape: int, pos: tuple[float, float, float], group: int) -> int:
        p = self._p
        body = int(p.createMultiBody(0, shape, basePosition=pos, physicsClientId=cid))
        p.setCollisionFilterGroupMask(body, -1, group, _ALL, physicsClientId=cid)
        return body

    def _mesh(self, cid: int, mesh: tuple[list[list[float]], list[int]]) -> int:
        p = self._p
        return int(
            p.createCollisionShape(
                p.GEOM_MESH,
                vertices=mesh[0],
                indices=mesh[1],
                flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
                physicsClientId=cid,
            )
        )

    def _build_collision_scene(self) -> None:
        p, cid = self._p, self._col_cid
        hx, hy, th, hz = world.HALF_X, world.HALF_Y, _WALL_THICKNESS_M / 2, world.WALL_HEIGHT_M / 2

        def shape(kind: int, **kw: Any) -> int:
            return int(p.createCollisionShape(kind, physicsClientId=cid, **kw))

        x_wall = shape(p.GEOM_BOX, halfExtents=[th, hy + 2 * th, hz])
        y_wall = shape(p.GEOM_BOX, halfExtents=[hx + 2 * th, th, hz])
        walls = [
            self._body(cid, x_wall, (hx + th, 0.0, hz), _WALLS),
            self._body(cid, x_wall, (-hx - th, 0.0, hz), _WALLS),
            self._body(cid, y_wall, (0.0, hy + th, hz), _WALLS),
            self._body(cid, y_wall, (0.0, -hy - th, hz), _WALLS),
        ]
        housing = shape(p.GEOM_CYLINDER, radius=world.HOUSING_RADIUS_M, height=0.1)
        housings = [
            self._body(cid, housing, (float(c[0]), float(c[1]), 0.05), _ALL)
            for c in world.HOUSING_CENTRES
        ]
        half = [world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH, world.ROBOT_HEIGHT_M / 2]
        self._col_robot = self._body(
            cid, shape(p.GEOM_BOX, halfExtents=half), (0.0, 0.0, world.ROBOT_HEIGHT_M / 2), _ROBOT
        )
        can = shape(p.GEOM_CYLINDER, radius=world.CAN_RADIUS_M, height=world.CAN_HEIGHT_M)
        self._col_can = self._body(cid, can, (0.0, 0.0, world.CAN_HEIGHT_M / 2), _CAN)
        self._fixed = [*walls, *housings]

    def _build_ray_scene(self) -> None:
        cid = self._ray_cid
        hx, hy, zt = world.HALF_X, world.HALF_Y, world.WALL_HEIGHT_M
        corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        vertices = [[x, y, z] for x, y in corners for z in (0.0, zt)]
        indices: list[int] = []
        for i in range(4):
            a, b = 2 * i, 2 * ((i + 1) % 4)
            indices += [a, b, b + 1, a, b + 1, a + 1]
        self._body(cid, self._mesh(cid, (vertices, indices)), (0.0, 0.0, 0.0), _WALLS)
        housing = self._mesh(cid, _prism(world.HOUSING_RADIUS_M, 0.1, _PRISM_SIDES))
        for c, g in zip(world.HOUSING_CENTRES, (_HOUSING_1, _HOUSING_2), strict=True):
            self._body(cid, housing, (float(c[0]), float(c[1]), 0.0), g)
        base = _box_mesh(world.ROBOT_HALF_LENGTH, world.ROBOT_HALF_WIDTH, world.ROBOT_HEIGHT_M)
        self._ray_robot = self._body(cid, self._mesh(cid, base), (0.0, 0.0, 0.0), _ROBOT)
        can = self._mesh(cid, _prism(world.CAN_RADIUS_M, world.CAN_HEIGHT_M, _PRISM_SIDES))
        self._ray_can = self._body(cid, can, (0.0, 0.0, 0.0), _CAN)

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
        self._place_ray(50.0, 50.0, 0.0, 60.0, 60.0)
        static = np.empty((2, world.NUM_BEAMS))
        for i, other in ((0, _HOUSING_2), (1, _HOUSING_1)):
            static[i] = self._cast(frm[i], to[i], _WALLS | other)
        self._corner_static = static
        self._beam_cos = np.cos(world.BEAM_ANGLES_RAD)
        self._beam_sin = np.sin(world.BEAM_ANGLES_RAD)
        self._robot_from = np.full((world.NUM_BEAMS, 3), z)
        self._robot_to = np.full((world.NUM_BEAMS, 3), z)

    def _place_ray(self, x: float, y: float, yaw: float, cx: float, cy: float) -> None:
        p, cid = self._p, self._ray_cid
        quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        p.resetBasePositionAndOrientation(self._ray_robot, (x, y, 0.0), quat, physicsClientId=cid)
        p.resetBasePositionAndOrientation(
            self._ray_can, (cx, cy, 0.0), (0, 0, 0, 1), physicsClientId=cid
        )

    def _place_collision(self, x: float, y: float, yaw: float, cx: float, cy: float) -> None:
        p, cid = self._p, self._col_cid
        quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        p.resetBasePositionAndOrientation(
            self._col_robot, (x, y, world.ROBOT_HEIGHT_M / 2), quat, physicsClientId=cid
        )
        p.resetBasePositionAndOrientation(
            self._col_can, (cx, cy, world.CAN_HEIGHT_M / 2), (0, 0, 0, 1), physicsClientId=cid
        )

    def _cast(self, frm: FloatArray, to: FloatArray, mask: int) -> FloatArray:
        hits = self._p.rayTestBatch(
            frm, to, collisionFilterMask=mask, physicsClientId=self._ray_cid
        )
        t = np.array([h[2] if h[0] >= 0 else math.inf for h in hits]) * world.MAX_RANGE_M
        return t

    # --- the Backend protocol ----------------------------------------------------------
    def scan(self, robot: FloatArray, can: FloatArray) -> FloatArray:
        k = robot.shape[0]
        out = np.empty((k, world.NUM_SENSORS, world.NUM_BEAMS))
        n = world.NUM_BEAMS
        for i in range(k):
            x, y, yaw = (float(v) for v in robot[i])
            self._place_ray(x, y, yaw, float(can[i, 0]), float(can[i, 1]))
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
        pts = self._p.getClosestPoints(a, b, 0.0, physicsClientId=self._col_cid)
        return any(pt[8] < -world.CONTACT_TOLERANCE_M for pt in pts)

    def collides(self, robot: FloatArray, can: FloatArray) -> BoolArray:
        k = robot.shape[0]
        out = np.zeros(k, dtype=bool)
        for i in range(k):
            x, y, yaw = (float(v) for v in robot[i])
            self._place_collision(x, y, yaw, float(can[i, 0]), float(can[i, 1]))
            out[i] = any(
                self._overlaps(self._col_robot, b) for b in (*self._fixed, self._col_can)
            ) or any(self._overlaps(self._col_can, b) for b in self._fixed)
        return out

    def close(self) -> None:
        """Disconnect both DIRECT clients (idempotent)."""
        for name in ("_ray_cid", "_col_cid"):
            cid = getattr(self, name, -1)
            if cid >= 0:
                setattr(self, name, -1)
                self._p.disconnect(cid)
