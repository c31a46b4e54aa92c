"""CDR bytes of the three ROS 2 messages the robot side speaks, pure (no zenoh, no rosbags).

ROS 2 carries a message as CDR (OMG XCDR version 1, the classic "plain CDR"): a 4-byte
encapsulation header, then the body, with every primitive aligned to its own size counted from
the start of the body. rmw_zenoh puts exactly these bytes in a zenoh sample's payload, as a DDS
middleware puts them in an RTPS submessage, and rosbag2 stores them unchanged.

- header: ``00 01 00 00`` (CDR little endian, no options); ``00 00`` is big endian, which the
  decoders read too, and nothing else is accepted;
- a ``string`` is a u32 byte count that includes the terminating NUL, the UTF-8 bytes, the NUL;
- a ``float32[]`` is a u32 element count, then the elements (aligned to 4).

The three layouts, field by field:

- ``sensor_msgs/msg/LaserScan``: ``header`` (``stamp.sec`` i32, ``stamp.nanosec`` u32,
  ``frame_id`` string), ``angle_min``, ``angle_max``, ``angle_increment``, ``time_increment``,
  ``scan_time``, ``range_min``, ``range_max`` (f32 each), ``ranges`` f32[], ``intensities`` f32[];
- ``geometry_msgs/msg/Twist``: ``linear`` x, y, z then ``angular`` x, y, z (f64 each);
- ``std_msgs/msg/UInt8``: ``data`` (u8).

``tests/unit/test_ros_cdr.py`` holds these encoders to ``rosbags``' byte for byte and decodes
our bytes with ``mcap-ros2-support``, an implementation independent of both.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "CDR_BE",
    "CDR_LE",
    "CdrError",
    "LaserScanMsg",
    "TwistMsg",
    "decode_laserscan",
    "decode_twist",
    "decode_uint8",
    "encode_laserscan",
    "encode_twist",
    "encode_uint8",
]

CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"
MAX_BEAMS = 65536  # a sanity bound on a foreign scan's arrays (a real lidar has a few thousand)
MAX_FRAME_ID_BYTES = 256


class CdrError(ValueError):
    """Bytes that are not the message they claim to be; ``reason`` is a short code."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class LaserScanMsg:
    """The fields of ``sensor_msgs/msg/LaserScan`` (REP 117: +inf no return, -inf too close,
    NaN an invalid reading)."""

    stamp_sec: int
    stamp_nanosec: int
    frame_id: str
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    intensities: npt.NDArray[np.float32] = field(
        default_factory=lambda: np.zeros(0, dtype=np.float32)
    )

    @property
    def stamp_s(self) -> float:
        return self.stamp_sec + self.stamp_nanosec * 1e-9


@dataclass(frozen=True)
class TwistMsg:
    """``geometry_msgs/msg/Twist`` in the body frame (REP 103: x forward, y left, z up)."""

    linear_x: float = 0.0
    linear_y: float = 0.0
    linear_z: float = 0.0
    angular_x: float = 0.0
    angular_y: float = 0.0
    angular_z: float = 0.0


def _pad(n: int, align: int) -> int:
    return (-n) % align


def encode_laserscan(msg: LaserScanMsg) -> bytes:
    name = msg.frame_id.encode("utf-8") + b"\x00"
    body = bytearray(struct.pack("<iII", msg.stamp_sec, msg.stamp_nanosec, len(name)))
    body += name
    body += b"\x00" * _pad(len(body), 4)
    body += struct.pack(
        "<7f",
        msg.angle_min,
        msg.angle_max,
        msg.angle_increment,
        msg.time_increment,
        msg.scan_time,
        msg.range_min,
        msg.range_max,
    )
    for arr in (msg.ranges, msg.intensities):
        values = np.ascontiguousarray(arr, dtype="<f4")
        body += struct.pack("<I", values.size) + values.tobytes()
    return CDR_LE + bytes(body)


class _Reader:
    """Reads a CDR body with alignment counted from the body's start."""

    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < 4:
            raise CdrError("truncated", f"{len(data)} bytes: not even a CDR header ({what})")
        if data[:2] == CDR_LE[:2] and data[2:4] == b"\x00\x00":
            self.endian = "<"
        elif data[:4] == CDR_BE:
            self.endian = ">"
        else:
            raise CdrError("bad_encapsulation", f"header {data[:4].hex()}, expected 00010000")
        self.body = memoryview(data)[4:]
        self.pos = 0
        self.what = what

    def take(self, fmt: str, align: int) -> tuple[Any, ...]:
        self.pos += _pad(self.pos, align)
        s = struct.Struct(self.endian + fmt)
        if self.pos + s.size > len(self.body):
            raise CdrError("truncated", f"{self.what} ends at byte {len(self.body)} of the body")
        out = s.unpack_from(self.body, self.pos)
        self.pos += s.size
        return out

    def string(self, limit: int) -> str:
        n = int(self.take("I", 4)[0])
        if n == 0 or n > limit or self.pos + n > len(self.body):
            raise CdrError("bad_string", f"string of {n} bytes in {self.what}")
        raw = bytes(self.body[self.pos : self.pos + n])
        self.pos += n
        if raw[-1] != 0:
            raise CdrError("bad_string", f"string without its NUL in {self.what}")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError("bad_string", f"string not UTF-8 in {self.what}") from None

    def floats(self) -> npt.NDArray[np.float32]:
        n = int(self.take("I", 4)[0])
        if n > MAX_BEAMS or self.pos + 4 * n > len(self.body):
            raise CdrError("bad_size", f"an array of {n} floats in {self.what}")
        out = np.frombuffer(self.body, dtype=self.endian + "f4", count=n, offset=self.pos)
        self.pos += 4 * n
        return out.astype(np.float32)

    def done(self) -> None:
        # a sender may pad the body to a multiple of 4 (or 8); anything longer is not this type
        if len(self.body) - self.pos >= 8:
            raise CdrError("bad_size", f"{len(self.body) - self.pos} bytes after {self.what}")


def decode_laserscan(data: bytes) -> LaserScanMsg:
    r = _Reader(bytes(data), "LaserScan")
    sec, nanosec = r.take("iI", 4)
    frame_id = r.string(MAX_FRAME_ID_BYTES)
    values = r.take("7f", 4)
    ranges = r.floats()
    intensities = r.floats()
    r.done()
    a0, a1, da, dt, st, rmin, rmax = (float(v) for v in values)
    return LaserScanMsg(
        int(sec), int(nanosec), frame_id, a0, a1, da, dt, st, rmin, rmax, ranges, intensities
    )


def encode_twist(msg: TwistMsg) -> bytes:
    return CDR_LE + struct.pack(
        "<6d",
        msg.linear_x,
        msg.linear_y,
        msg.linear_z,
        msg.angular_x,
        msg.angular_y,
        msg.angular_z,
    )


def decode_twist(data: bytes) -> TwistMsg:
    r = _Reader(bytes(data), "Twist")
    values = [float(v) for v in r.take("6d", 8)]
    r.done()
    if not all(math.isfinite(v) for v in values):
        raise CdrError("bad_value", f"a Twist with a value that is not finite: {values}")
    return TwistMsg(*values)


def encode_uint8(value: int) -> bytes:
    return CDR_LE + struct.pack("<B", value)


def decode_uint8(data: bytes) -> int:
    r = _Reader(bytes(data), "UInt8")
    value = int(r.take("B", 1)[0])
    r.done()
    return value
