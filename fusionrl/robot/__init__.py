"""The robot side (docs/robot.md): the trained policy driving from lidars that
arrive over a lossy link, with the simulator behind the same interface as the hardware.

Processes, each its own ``fusion robot <what>`` command: the **plant** (:mod:`fusionrl.robot.plant`,
the arena applying actions at 10 Hz; on a real robot the base driver), one **sensor node** per
lidar (:mod:`fusionrl.robot.sensor_node`, publishing scans in the :mod:`fusionrl.robot.scan` format,
a corner node through its :mod:`fusionrl.robot.link` model), and the **policy node**
(:mod:`fusionrl.robot.policy_node`, fusing what arrived, :mod:`fusionrl.robot.fuse`, and running
ONNX or torch, :mod:`fusionrl.robot.inference`). ``fusion robot`` starts them all
(:mod:`fusionrl.robot.launch`).

Public names: :class:`RobotConfig`, :class:`LinkConfig`, :class:`Link`, :class:`SensorTable`,
and the scan and action messages' ``encode_*`` / ``decode_*``.
"""

from __future__ import annotations

from fusionrl.robot.config import LinkConfig, RobotConfig
from fusionrl.robot.fuse import SensorTable
from fusionrl.robot.link import Link
from fusionrl.robot.scan import (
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
