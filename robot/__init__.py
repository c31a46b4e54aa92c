"""The robot side (docs/robot.md): the trained policy driving from lidars that
arrive over a lossy link, with the simulator behind the same interface as the hardware.

Processes, each its own ``fusion robot <what>`` command: the **plant** (:mod:`robot.plant`,
the arena applying actions at 10 Hz; on a real robot the base driver), one **sensor node** per
lidar (:mod:`robot.sensor_node`, publishing scans in the :mod:`robot.scan` format, a corner
node through its :mod:`robot.link` model), and the **policy node** (:mod:`robot.policy_node`,
fusing what arrived, :mod:`robot.fuse`, and running ONNX or torch, :mod:`robot.inference`).
``fusion robot`` starts them all (:mod:`robot.launch`).

Public names: :class:`RobotConfig`, :class:`LinkConfig`, :class:`Link`, :class:`SensorTable`,
and the scan and action messages' ``encode_*`` / ``decode_*``.
"""

from __future__ import annotations

from robot.config import LinkConfig, RobotConfig
from robot.fuse import SensorTable
from robot.link import Link
from robot.scan import (
    ActionMessage,
    Scan,
    ScanError,
    decode_action,
    decode_clock,
    decode_scan,
    encode_action,
    encode_clock,
    encode_scan,
)

__all__ = [
    "ActionMessage",
    "Link",
    "LinkConfig",
    "RobotConfig",
    "Scan",
    "ScanError",
    "SensorTable",
    "decode_action",
    "decode_clock",
    "decode_scan",
    "encode_action",
    "encode_clock",
    "encode_scan",
]
