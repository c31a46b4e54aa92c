"""The ROS 2 messages' CDR bytes (fusionrl.robot.ros.cdr): golden bytes from rosbags' serializer,
our bytes read by mcap-ros2-support's decoder (independent of both), round trips and refusals."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from mcap import records as mcap_records
from mcap_ros2 import decoder as mcap_ros2_decoder
from rosbags import typesys as rosbags_typesys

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
from fusionrl.robot.ros.topics import ACTION_TWISTS

LASER = "sensor_msgs/msg/LaserScan"
TWIST = "geometry_msgs/msg/Twist"
UINT8 = "std_msgs/msg/UInt8"


@pytest.fixture(scope="module")
def store() -> Any:
    return rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)


def _scan(frame_id: str, ranges: list[float], intensities: Sequence[float] = ()) -> LaserScanMsg:
    return LaserScanMsg(
        stamp_sec=1_766_000_000,
        stamp_nanosec=123_456_789,
        frame_id=frame_id,
        angle_min=-math.pi / 2 + math.pi / 256,
        angle_max=math.pi / 2 - math.pi / 256,
        angle_increment=math.pi / 128,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.02,
        range_max=5.6,
        ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.asarray(intensities, dtype=np.float32),
    )


def _rosbags_scan(store: Any, msg: LaserScanMsg) -> bytes:
    t = store.types
    ros = t[LASER](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=msg.stamp_sec, nanosec=msg.stamp_nanosec),
            frame_id=msg.frame_id,
        ),
        angle_min=msg.angle_min,
        angle_max=msg.angle_max,
        angle_increment=msg.angle_increment,
        time_increment=msg.time_increment,
        scan_time=msg.scan_time,
        range_min=msg.range_min,
        range_max=msg.range_max,
        ranges=msg.ranges,
        intensities=msg.intensities,
    )
    return bytes(store.serialize_cdr(ros, LASER))


def _mcap_decoder(store, typename: str) -> Any:
    text, _ = store.generate_msgdef(typename, ros_version=2)
    schema = mcap_records.Schema(id=1, name=typename, encoding="ros2msg", data=text.encode())
    return mcap_ros2_decoder.DecoderFactory().decoder_for("cdr", schema)


# frame ids of 0 to 4 bytes plus NUL put the float block at each offset modulo 4 (the padding)
SCANS = [
    _scan("", [1.0, 2.0]),
    _scan("a", [0.5]),
    _scan("ab", [1.0, math.inf]),
    _scan("abc", [0.0, 0.0, 5.6]),
    _scan("corner1_laser", [math.inf] * 128, [1.0] * 128),
    _scan("robot_laser", list(np.linspace(0.02, 5.6, 128))),
]


@pytest.mark.parametrize("msg", SCANS, ids=lambda m: f"frame_{len(m.frame_id)}_{m.ranges.size}")
def test_laserscan_bytes_equal_rosbags(store: Any, msg: LaserScanMsg) -> None:
    ours = encode_laserscan(msg)
    assert ours == _rosbags_scan(store, msg)
    assert ours[:4] == b"\x00\x01\x00\x00"


@pytest.mark.parametrize("msg", SCANS, ids=lambda m: f"frame_{len(m.frame_id)}_{m.ranges.size}")
def test_laserscan_decoded_by_mcap_ros2(store: Any, msg: LaserScanMsg) -> None:
    got = _mcap_decoder(store, LASER)(encode_laserscan(msg))
    assert got.header.frame_id == msg.frame_id
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (msg.stamp_sec, msg.stamp_nanosec)
    assert got.angle_increment == pytest.approx(msg.angle_increment, rel=1e-6)
    assert got.range_max == pytest.approx(5.6, rel=1e-6)
    np.testing.assert_array_equal(np.asarray(got.ranges, dtype=np.float32), msg.ranges)
    np.testing.assert_array_equal(np.asarray(got.intensities, dtype=np.float32), msg.intensities)


@pytest.mark.parametrize("msg", SCANS, ids=lambda m: f"frame_{len(m.frame_id)}_{m.ranges.size}")
def test_laserscan_round_trip_and_rosbags_bytes_decode(store: Any, msg: LaserScanMsg) -> None:
    back = decode_laserscan(_rosbags_scan(store, msg))
    assert back.frame_id == msg.frame_id and back.stamp_nanosec == msg.stamp_nanosec
    np.testing.assert_array_equal(back.ranges, msg.ranges)
    assert encode_laserscan(back) == encode_laserscan(msg)


@pytest.mark.parametrize("action", range(7))
def test_the_seven_twists_equal_rosbags_and_decode(store: Any, action: int) -> None:
    tw = ACTION_TWISTS[action]
    t = store.types
    vec = t["geometry_msgs/msg/Vector3"]
    ros = t[TWIST](
        linear=vec(x=tw.linear_x, y=tw.linear_y, z=tw.linear_z),
        angular=vec(x=tw.angular_x, y=tw.angular_y, z=tw.angular_z),
    )
    ours = encode_twist(tw)
    assert ours == bytes(store.serialize_cdr(ros, TWIST))
    got = _mcap_decoder(store, TWIST)(ours)
    assert (got.linear.x, got.linear.y, got.angular.z) == (tw.linear_x, tw.linear_y, tw.angular_z)
    assert decode_twist(ours) == tw


def test_uint8_equals_rosbags(store: Any) -> None:
    for v in (0, 6, 255):
        ours = encode_uint8(v)
        assert ours == bytes(store.serialize_cdr(store.types[UINT8](data=v), UINT8))
        assert _mcap_decoder(store, UINT8)(ours).data == v
        assert decode_uint8(ours) == v


def test_big_endian_cdr_is_read(store: Any) -> None:
    msg = SCANS[2]
    ros = store.deserialize_cdr(_rosbags_scan(store, msg), LASER)
    be = bytes(store.serialize_cdr(ros, LASER, little_endian=False))
    assert be[:2] == b"\x00\x00"
    back = decode_laserscan(be)
    assert back.frame_id == "ab" and back.ranges[1] == np.inf


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda b: b[:3], "truncated"),
        (lambda b: b"\x00\x02\x00\x00" + b[4:], "bad_encapsulation"),
        (lambda b: b[:-4], "truncated"),
        (lambda b: b[:-8], "bad_size"),  # two ranges announced, one there
        (lambda b: b + bytes(8), "bad_size"),
        (lambda b: b[:12] + (10**6).to_bytes(4, "little") + b[16:], "bad_string"),
        (lambda b: b[:12] + (0).to_bytes(4, "little") + b[16:], "bad_string"),
        (lambda b: b[:18] + b"\x01" + b[19:], "bad_string"),  # the frame id's NUL
    ],
    ids=[
        "header",
        "encapsulation",
        "short",
        "short_array",
        "trailing",
        "huge_string",
        "empty_string",
        "no_nul",
    ],
)
def test_malformed_laserscan_is_refused_by_reason(mutate: Any, reason: str) -> None:
    data = encode_laserscan(_scan("ab", [1.0, 2.0]))  # CDR header 4, stamp 8, length 4, "ab\0"
    with pytest.raises(CdrError) as err:
        decode_laserscan(mutate(data))
    assert err.value.reason == reason


def test_a_twist_that_is_not_finite_is_refused() -> None:
    with pytest.raises(CdrError, match="bad_value"):
        decode_twist(encode_twist(TwistMsg(linear_x=math.nan)))
    with pytest.raises(CdrError, match="truncated"):
        decode_twist(encode_twist(TwistMsg())[:-1])
