"""The robot side's ROS 2 topics, and what the policy node makes of them, pure (no zenoh).

- ``/robot/scan``, ``/corner1/scan``, ``/corner2/scan``: ``sensor_msgs/msg/LaserScan``, one per
  sensor node (node ``<sensor>_lidar``), sensor-data QoS (best effort, volatile, keep last 5);
- ``/cmd_vel``: ``geometry_msgs/msg/Twist`` from the policy node (node ``policy``) every tick,
  reliable, volatile, keep last 10;
- ``/robot/action``: ``std_msgs/msg/UInt8``, the same tick's discrete action
  (``fusionrl.core.spec.ACTIONS`` order; 6 is grip), same QoS.

The policy node hears LaserScan from any publisher on ``<domain>/*/scan/<LaserScan>/*``: any
node, any type hash (a Humble publisher writes ``TypeHashNotSupported``); the topic's first
name says which lidar it is, so a real driver is remapped onto ``/<sensor>/scan``.

**Velocities** (:data:`ACTION_TWISTS`): the arena's motion per 100 ms step (docs/arena.md) as
a body-frame velocity held for the step, REP 103 axes (x forward, y left, yaw counter-clockwise
positive): forward and backward +-0.6 m/s along x, left and right +-0.6 m/s along y (the YouBot
is omnidirectional), rotate_cw -1.745 rad/s and rotate_ccw +1.745 rad/s about z (10 degrees a
step), grip 0 (the base stands while the arm grips). A base that gets no command stops, and the
node sends a zero Twist when it shuts down.
"""

from __future__ import annotations

from fusionrl import arena  # its public `world`: the geometry and the actions
from fusionrl.core.spec import SENSORS
from fusionrl.robot.ros.cdr import CdrError, TwistMsg, decode_laserscan
from fusionrl.robot.ros.names import LASER_SCAN, AttachmentError, decode_attachment
from fusionrl.robot.ros.scans import from_laserscan
from fusionrl.robot.scan import Scan, ScanError

__all__ = [
    "ACTION_TOPIC",
    "ACTION_TWISTS",
    "CMD_VEL_TOPIC",
    "SCAN_TOPICS",
    "decode_ros_scan",
    "scan_subscription_key",
    "sensor_of_key",
]

SCAN_TOPICS: dict[str, str] = {s: f"/{s}/scan" for s in SENSORS}
CMD_VEL_TOPIC = "/cmd_vel"
ACTION_TOPIC = "/robot/action"

_V = arena.world.TRANSLATION_STEP_M / arena.world.STEP_S
_W = arena.world.ROTATION_STEP_RAD / arena.world.STEP_S
ACTION_TWISTS: tuple[TwistMsg, ...] = (
    TwistMsg(linear_x=_V),  # forward
    TwistMsg(linear_x=-_V),  # backward
    TwistMsg(linear_y=_V),  # left
    TwistMsg(linear_y=-_V),  # right
    TwistMsg(angular_z=-_W),  # rotate_cw
    TwistMsg(angular_z=_W),  # rotate_ccw
    TwistMsg(),  # grip
)


def scan_subscription_key(domain_id: int) -> str:
    """Every LaserScan on a one-name namespace of the domain, whatever its type hash."""
    return f"{domain_id}/*/scan/{LASER_SCAN.dds_name}/*"


def sensor_of_key(key: str) -> int | None:
    """The lidar a LaserScan key is for (``0/corner1/scan/...`` -> 1), None for another topic."""
    parts = key.split("/")
    if len(parts) != 5 or parts[2] != "scan" or parts[1] not in SENSORS:
        return None
    return SENSORS.index(parts[1])


def decode_ros_scan(index: int, payload: bytes, attachment: bytes | None) -> Scan:
    """A LaserScan sample as the table's :class:`fusionrl.robot.scan.Scan`: seq from the attachment,
    epoch from its GID (a restarted publisher is a new one), capture time the header's stamp.
    :class:`ScanError` names the first problem (attachment first: a sample without one is never
    used, as rmw_zenoh would not use it)."""
    try:
        att = decode_attachment(attachment)
        msg = decode_laserscan(payload)
    except (AttachmentError, CdrError) as exc:
        raise ScanError(exc.reason, str(exc)) from exc
    ranges = from_laserscan(msg)
    return Scan(
        sensor=index,
        seq=att.sequence_number,
        epoch=att.epoch,
        capture_time_s=msg.stamp_s,
        ranges=ranges,
    )
