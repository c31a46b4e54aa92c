"""The three lidars' frames (REP 105 names), as static transforms, pure.

- ``arena``: the fixed frame of the cage, origin at the floor's centre, x along its 2.7 m
  side, y along its 1.8 m side, z up (docs/arena.md, Frames). On a real robot it is the map
  frame of whatever localises the base.
- ``base_link``: the base, origin on the floor under its centre, x forward (the heading).
- ``robot_laser``: the robot's lidar, at the centre of the base's front face (0.29 m ahead of
  the centre) in the scan plane 0.07 m above the floor, looking along the heading. Child of
  ``base_link``.
- ``corner1_laser``, ``corner2_laser``: the corner lidars, 5 cm from each wall of opposite
  corners, looking along the corner's bisector into the arena (yaw +45 and -135 degrees), in
  the same plane. Children of ``arena``: they do not move.

In each laser frame beam 0 of a LaserScan points at ``angle_min`` (-pi/2 + pi/256, to the right)
and the beams run counter-clockwise to the left, as REP 117 and our networks agree. The pose of
``base_link`` in ``arena`` is the plant's (or the localisation's) to publish; none of our nodes
does. :func:`launch_lines` gives the three ``static_transform_publisher`` commands
(docs/robot.md, Frames, lists them and a test keeps the two equal).
"""

from __future__ import annotations

from dataclasses import dataclass

from fusionrl import arena  # its public `world`: the geometry and the actions
from fusionrl.robot.ros.scans import FRAME_IDS

__all__ = ["StaticTransform", "launch_lines", "static_transforms"]


@dataclass(frozen=True)
class StaticTransform:
    parent: str
    child: str
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float

    def launch_line(self) -> str:
        return (
            "ros2 run tf2_ros static_transform_publisher "
            f"--x {self.x_m:.4f} --y {self.y_m:.4f} --z {self.z_m:.4f} --yaw {self.yaw_rad:.4f} "
            f"--frame-id {self.parent} --child-frame-id {self.child}"
        )


def static_transforms() -> list[StaticTransform]:
    z = arena.world.SCAN_HEIGHT_M
    out = [
        StaticTransform(
            "base_link", FRAME_IDS["robot"], arena.world.ROBOT_LIDAR_OFFSET_M, 0.0, z, 0.0
        )
    ]
    for name, (x, y, yaw) in zip(
        ("corner1", "corner2"), arena.world.CORNER_SENSOR_POSES, strict=True
    ):
        out.append(StaticTransform("arena", FRAME_IDS[name], float(x), float(y), z, float(yaw)))
    return out


def launch_lines() -> list[str]:
    return [t.launch_line() for t in static_transforms()]
