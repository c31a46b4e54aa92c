"""The robot side's messages: a lidar scan, the policy's action, and lock-step clock marks.

**Scan** (``robot/scan/<sensor>``, and the plant's raw frames on ``robot/frame/<sensor>``): what
a driver for the Hokuyo URG-04LX-UG01 of Sec. III publishes, downsampled to the 128 beams the
networks take (Sec. V). It carries the same fields as a ROS ``sensor_msgs/LaserScan`` (the
paper's robot spoke ROS), in a fixed little-endian layout, ``struct`` format ``<4sHBBHQQdffff``
(50 bytes), then the ranges:

======================  =====  ===============================================================
magic                   4s     ``FSCN``
version                 u16    1
sensor                  u8     0 robot, 1 corner1, 2 corner2 (``fusionrl.core.spec.SENSORS``)
flags                   u8     0
beams                   u16    128
seq                     u64    the node's scan number, from 0 per node process
epoch                   u64    a random id the node drew at start (a restart is a new epoch)
capture_time_s          f64    when the scan was taken: Unix time (s) on a wall clock that all
                               hosts share (NTP/PTP); in lock-step mode the virtual time t x tick
angle_min_rad           f32    bearing of beam 0: -pi/2 + pi/256 (beam 0 is the rightmost)
angle_increment_rad     f32    pi/128: beams run clockwise-most to counter-clockwise-most
range_min_m             f32    0.02 (the URG-04LX's minimum)
range_max_m             f32    5.6 (its maximum)
ranges                  f32 x  metres, in beam order
                        beams
======================  =====  ===============================================================

A beam with no echo (the device's error codes below 20 mm, no return, or beyond 5.6 m) reads
**0.0**: the value the networks were trained on (Sec. VI, "missing values ... set to 0") and
the arena's ``NO_ECHO``. NaN and infinity never occur in a valid scan (a driver following
ROS REP 117, which writes them for "no return", maps them to 0 before publishing), so a scan
that holds one is malformed and dropped whole, like a wrong shape (:class:`ScanError`).

**Action** (``robot/action``), ``<4sHBBQddf`` (38 bytes): magic ``FACT``, version 1, the action
(u8, ``fusionrl.core.spec.ACTIONS`` order), the ``present`` mask used (u8, bit i for sensor i), the
tick (u64), the capture time of the robot lidar's scan the decision used (f64, 0 when it had none),
the time of the decision (f64) and the inference time (f32 s).

**Clock mark** (``robot/clock/<sensor>``, lock-step mode only), ``<4sHQQQ`` (30 bytes): magic
``FCLK``, version 1, the tick the node has handled, its epoch, and the seq of the last scan it
published by then (``NO_SEQ`` when none): the virtual clock's passing, carrying no scan.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fusionrl.core.spec import ACTIONS, NUM_BEAMS, SENSORS

__all__ = [
    "ANGLE_INCREMENT_RAD",
    "ANGLE_MIN_RAD",
    "NO_SEQ",
    "RANGE_MAX_M",
    "RANGE_MIN_M",
    "ActionMessage",
    "Scan",
    "ScanError",
    "decode_action",
    "decode_clock",
    "decode_scan",
    "encode_action",
    "encode_clock",
    "encode_scan",
]

SCAN_MAGIC = b"FSCN"
ACTION_MAGIC = b"FACT"
CLOCK_MAGIC = b"FCLK"
VERSION = 1
_SCAN = struct.Struct("<4sHBBHQQdffff")
_ACTION = struct.Struct("<4sHBBQddf")
_CLOCK = struct.Struct("<4sHQQQ")
NO_SEQ = (1 << 64) - 1

# The arena's beam layout (docs/arena.md, Frames): 128 equal bins over 180 degrees.
ANGLE_INCREMENT_RAD = math.pi / NUM_BEAMS
ANGLE_MIN_RAD = -math.pi / 2 + ANGLE_INCREMENT_RAD / 2
RANGE_MIN_M = 0.02
RANGE_MAX_M = 5.6
_ANGLE_TOL = 1e-4


class ScanError(ValueError):
    """A message that is not a valid scan, action or clock mark; ``reason`` is a short code."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Scan:
    sensor: int
    seq: int
    epoch: int
    capture_time_s: float
    ranges: npt.NDArray[np.float32]  # (128,) metres, 0 = no echo


@dataclass(frozen=True)
class ActionMessage:
    action: int
    present: tuple[bool, bool, bool]
    tick: int
    capture_time_s: float
    decided_time_s: float
    inference_s: float


def encode_scan(scan: Scan) -> bytes:
    ranges = np.ascontiguousarray(scan.ranges, dtype="<f4")
    head = _SCAN.pack(
        SCAN_MAGIC,
        VERSION,
        scan.sensor,
        0,
        ranges.size,
        scan.seq,
        scan.epoch,
        scan.capture_time_s,
        ANGLE_MIN_RAD,
        ANGLE_INCREMENT_RAD,
        RANGE_MIN_M,
        RANGE_MAX_M,
    )
    return head + ranges.tobytes()


def decode_scan(data: bytes, *, expect_sensor: int | None = None) -> Scan:
    """Check everything, then decode; :class:`ScanError` names the first problem."""
    data = bytes(data)
    if len(data) < _SCAN.size:
        raise ScanError("truncated", f"{len(data)} bytes, the header alone is {_SCAN.size}")
    magic, version, sensor, flags, beams, seq, epoch, t, a0, da, rmin, rmax = _SCAN.unpack_from(
        data
    )
    if magic != SCAN_MAGIC:
        raise ScanError("bad_magic", f"{magic!r} is not {SCAN_MAGIC!r}")
    if version != VERSION:
        raise ScanError("bad_version", f"version {version}, this build reads {VERSION}")
    if sensor >= len(SENSORS) or (expect_sensor is not None and sensor != expect_sensor):
        raise ScanError("bad_sensor", f"sensor {sensor} on the key of sensor {expect_sensor}")
    if flags != 0:
        raise ScanError("bad_flags", f"flags {flags}, expected 0")
    if beams != NUM_BEAMS:
        raise ScanError("bad_shape", f"{beams} beams, the networks take {NUM_BEAMS}")
    if len(data) != _SCAN.size + 4 * beams:
        raise ScanError("bad_size", f"{len(data)} bytes for {beams} beams")
    if abs(a0 - ANGLE_MIN_RAD) > _ANGLE_TOL or abs(da - ANGLE_INCREMENT_RAD) > _ANGLE_TOL:
        raise ScanError("bad_geometry", f"angle_min {a0:.5f}, increment {da:.5f} rad")
    if not math.isfinite(t) or t < 0:
        raise ScanError("bad_time", f"capture time {t!r}")
    ranges = np.frombuffer(data, dtype="<f4", offset=_SCAN.size).astype(np.float32)
    if not np.isfinite(ranges).all():
        raise ScanError("bad_value", f"{int((~np.isfinite(ranges)).sum())} NaN or inf ranges")
    valid = (ranges == 0) | ((ranges >= rmin - 1e-6) & (ranges <= RANGE_MAX_M + 1e-6))
    if not valid.all() or rmax > RANGE_MAX_M + 1e-6:
        raise ScanError("bad_range", f"{int((~valid).sum())} ranges outside 0 or [{rmin}, {rmax}]")
    return Scan(sensor=sensor, seq=seq, epoch=epoch, capture_time_s=t, ranges=ranges)


def encode_action(msg: ActionMessage) -> bytes:
    bits = sum(1 << i for i, p in enumerate(msg.present) if p)
    return _ACTION.pack(
        ACTION_MAGIC,
        VERSION,
        msg.action,
        bits,
        msg.tick,
        msg.capture_time_s,
        msg.decided_time_s,
        msg.inference_s,
    )


def decode_action(data: bytes) -> ActionMessage:
    data = bytes(data)
    if len(data) != _ACTION.size:
        raise ScanError("bad_size", f"an action is {_ACTION.size} bytes, got {len(data)}")
    magic, version, action, bits, tick, t_capture, t_decided, inference = _ACTION.unpack(data)
    if magic != ACTION_MAGIC or version != VERSION:
        raise ScanError("bad_magic", f"{magic!r} version {version}")
    if action >= len(ACTIONS) or bits >= 1 << len(SENSORS):
        raise ScanError("bad_action", f"action {action}, present bits {bits}")
    present = (bool(bits & 1), bool(bits & 2), bool(bits & 4))
    return ActionMessage(action, present, tick, t_capture, t_decided, inference)


def encode_clock(tick: int, epoch: int, last_seq: int) -> bytes:
    return _CLOCK.pack(CLOCK_MAGIC, VERSION, tick, epoch, last_seq)


def decode_clock(data: bytes) -> tuple[int, int, int]:
    """``(tick, epoch, last_seq)`` of a clock mark."""
    data = bytes(data)
    if len(data) != _CLOCK.size:
        raise ScanError("bad_size", f"a clock mark is {_CLOCK.size} bytes, got {len(data)}")
    magic, version, tick, epoch, last_seq = _CLOCK.unpack(data)
    if magic != CLOCK_MAGIC or version != VERSION:
        raise ScanError("bad_magic", f"{magic!r} version {version}")
    return tick, epoch, last_seq
