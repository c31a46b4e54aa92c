"""ROS 2 on the robot side (docs/robot.md, "ROS 2 topics"): the sensor and policy nodes speak
``sensor_msgs/msg/LaserScan``, ``geometry_msgs/msg/Twist`` and ``std_msgs/msg/UInt8`` over zenoh
exactly as rmw_zenoh carries them, so ROS 2 tools and drivers under rmw_zenoh see and drive them
without a bridge and without a ROS install here.

Pure modules (no zenoh): :mod:`fusionrl.robot.ros.cdr` (the CDR bytes),
:mod:`fusionrl.robot.ros.names` (keys, liveliness tokens, QoS strings, attachments),
:mod:`fusionrl.robot.ros.scans` (our scans as LaserScan and back, resampling a foreign geometry),
:mod:`fusionrl.robot.ros.topics` (the topics, the action-to-Twist table, the policy's decode),
:mod:`fusionrl.robot.ros.frames` (the lidars' frames). On zenoh: :mod:`fusionrl.robot.ros.bus` (a
ROS 2 node's tokens, publishers, subscriptions) and :mod:`fusionrl.robot.ros.nodes` (the sensor and
policy nodes' ROS ends). Public names below.
"""

from __future__ import annotations

from fusionrl.robot.ros.cdr import (
    CdrError,
    LaserScanMsg,
    TwistMsg,
    decode_laserscan,
    decode_twist,
    decode_uint8,
    encode_laserscan,
    encode_twist,
    encode_uint8,
)
from fusionrl.robot.ros.names import (
    Attachment,
    AttachmentError,
    MsgType,
    Qos,
    decode_attachment,
    encode_attachment,
    topic_key,
)
from fusionrl.robot.ros.scans import from_laserscan, to_laserscan

__all__ = [
    "Attachment",
    "AttachmentError",
    "CdrError",
    "LaserScanMsg",
    "MsgType",
    "Qos",
    "TwistMsg",
    "decode_attachment",
    "decode_laserscan",
    "decode_twist",
    "decode_uint8",
    "encode_attachment",
    "encode_laserscan",
    "encode_twist",
    "encode_uint8",
    "from_laserscan",
    "to_laserscan",
    "topic_key",
]
