"""Our scans as LaserScan and back (fusionrl.robot.ros.scans), the policy's decode of a ROS sample
and the action-to-Twist table (fusionrl.robot.ros.topics): pure, no zenoh."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from fusionrl.arena import world
from fusionrl.robot.ros.cdr import LaserScanMsg, encode_laserscan
from fusionrl.robot.ros.names import Attachment, encode_attachment
from fusionrl.robot.ros.scans import from_laserscan, to_laserscan
from fusionrl.robot.ros.topics import ACTION_TWISTS, decode_ros_scan
from fusionrl.robot.scan import ANGLE_INCREMENT_RAD, ANGLE_MIN_RAD, ScanError


def _ours(seed: int = 0) -> np.ndarray:
    r = np.random.default_rng(seed).uniform(0.1, 5.0, 128).astype(np.float32)
    r[[3, 50, 127]] = 0.0
    return r


def _foreign(ranges: np.ndarray, angle_min: float, inc: float, **kw: Any) -> LaserScanMsg:
    msg = to_laserscan(
        np.zeros(128, np.float32), capture_time_s=10.0, frame_id="x", scan_time_s=0.1
    )
    return dataclasses.replace(
        msg,
        ranges=np.asarray(ranges, np.float32),
        angle_min=angle_min,
        angle_increment=inc,
        angle_max=angle_min + (len(ranges) - 1) * inc,
        **kw,
    )


def test_out_no_echo_is_inf_and_the_geometry_is_the_networks() -> None:
    r = _ours()
    msg = to_laserscan(r, capture_time_s=1766000000.25, frame_id="corner1_laser", scan_time_s=0.1)
    assert (msg.stamp_sec, msg.stamp_nanosec) == (1766000000, 250_000_000)
    assert (
        np.isinf(msg.ranges[[3, 50, 127]]).all()
        and np.isfinite(np.delete(msg.ranges, [3, 50, 127])).all()
    )
    assert msg.angle_min == pytest.approx(-math.pi / 2 + math.pi / 256)
    assert msg.angle_max == pytest.approx(math.pi / 2 - math.pi / 256)
    assert msg.angle_increment == pytest.approx(math.pi / 128)
    assert (msg.range_min, msg.range_max) == (0.02, 5.6)
    np.testing.assert_array_equal(from_laserscan(msg), r)


def test_nan_inf_and_out_of_range_become_no_echo() -> None:
    r = _ours()
    bad = r.copy()
    bad[[0, 1, 2, 4, 5]] = [np.nan, np.inf, -np.inf, 0.01, 7.0]
    out = from_laserscan(_foreign(bad, ANGLE_MIN_RAD, ANGLE_INCREMENT_RAD))
    assert (out[[0, 1, 2, 4, 5]] == 0).all()
    np.testing.assert_array_equal(np.delete(out, [0, 1, 2, 4, 5]), np.delete(r, [0, 1, 2, 4, 5]))
    # the message's own limits count too: a reading beyond its range_max is no echo
    narrow = from_laserscan(_foreign(r, ANGLE_MIN_RAD, ANGLE_INCREMENT_RAD, range_max=2.0))
    assert ((narrow == 0) | (narrow <= 2.0)).all() and (narrow[r > 2.0] == 0).all()


def test_a_denser_lidar_gives_each_bin_its_nearest_echo() -> None:
    r = _ours()
    dense = np.repeat(r, 4)
    dense[1::4] = np.where(r > 0, r * 0.5, 0)  # one nearer echo per bin
    out = from_laserscan(_foreign(dense, -math.pi / 2 + math.pi / 1024, math.pi / 512))
    np.testing.assert_allclose(out, np.where(r > 0, r * 0.5, 0), rtol=1e-6)


def test_a_sparser_lidar_fills_each_bin_from_the_beam_that_covers_it() -> None:
    sparse = np.arange(1, 65, dtype=np.float32) * 0.05
    out = from_laserscan(_foreign(sparse, -math.pi / 2 + math.pi / 128, math.pi / 64))
    np.testing.assert_allclose(out, np.repeat(sparse, 2), rtol=1e-6)


def test_a_reversed_and_a_narrower_scan() -> None:
    r = _ours()
    rev = from_laserscan(_foreign(r[::-1], -ANGLE_MIN_RAD, -ANGLE_INCREMENT_RAD))
    np.testing.assert_array_equal(rev, r)
    # 90 degrees in the middle: the bins outside its field of view read no echo
    mid = from_laserscan(
        _foreign(r[32:96], ANGLE_MIN_RAD + 32 * ANGLE_INCREMENT_RAD, ANGLE_INCREMENT_RAD)
    )
    assert (mid[:32] == 0).all() and (mid[96:] == 0).all()
    np.testing.assert_array_equal(mid[32:96], r[32:96])
    # a 270 degree lidar (a UST-10LX, 1081 beams): the rear beams fall outside every bin
    wide = np.full(1081, 1.5, np.float32)
    out = from_laserscan(_foreign(wide, -3 * math.pi / 4, 1.5 * math.pi / 1080))
    assert out.shape == (128,) and (out == np.float32(1.5)).all()


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"ranges": np.zeros(0, np.float32)}, "bad_shape"),
        ({"intensities": np.ones(3, np.float32)}, "bad_shape"),
        ({"angle_increment": 0.0}, "bad_geometry"),
        ({"angle_min": math.nan}, "bad_geometry"),
        ({"angle_increment": 0.1}, "bad_geometry"),  # 127 x 0.1 rad: more than a turn
        ({"stamp_nanosec": 1_000_000_000}, "bad_time"),
        ({"stamp_sec": -1}, "bad_time"),
        ({"range_max": math.inf}, "bad_range"),
        ({"range_min": 3.0, "range_max": 2.0}, "bad_range"),
    ],
    ids=lambda v: v if isinstance(v, str) else "-".join(v),
)
def test_an_unusable_laserscan_is_refused(change: dict[str, Any], reason: str) -> None:
    msg = dataclasses.replace(
        to_laserscan(_ours(), capture_time_s=1.0, frame_id="x", scan_time_s=0.1), **change
    )
    with pytest.raises(ScanError) as err:
        from_laserscan(msg)
    assert err.value.reason == reason


def test_the_policys_decode_wants_the_attachment_first() -> None:
    r = _ours()
    payload = encode_laserscan(to_laserscan(r, capture_time_s=5.5, frame_id="x", scan_time_s=0.1))
    gid = (42).to_bytes(8, "little") + bytes(8)
    att = encode_attachment(Attachment(9, 1, gid))
    scan = decode_ros_scan(2, payload, att)
    assert (scan.sensor, scan.seq, scan.epoch, scan.capture_time_s) == (2, 9, 42, 5.5)
    np.testing.assert_array_equal(scan.ranges, r)
    for bad_att, reason in ((None, "no_attachment"), (att[:-1], "bad_attachment")):
        with pytest.raises(ScanError) as err:
            decode_ros_scan(2, payload, bad_att)
        assert err.value.reason == reason
    with pytest.raises(ScanError) as err:
        decode_ros_scan(2, payload[:-4], att)
    assert err.value.reason == "truncated"


@pytest.mark.parametrize("action", range(7))
def test_each_twist_held_for_a_step_is_the_arenas_motion(action: int) -> None:
    tw = ACTION_TWISTS[action]
    start = np.array([[0.3, -0.2, 0.7]])
    want = world.apply_actions(start, np.array([action]))[0]
    # a body-frame velocity held for one step from heading 0.7: translation first (the arena's
    # actions translate or rotate, never both)
    assert tw.linear_x * tw.angular_z == 0 and tw.linear_y * tw.angular_z == 0
    c, s = math.cos(0.7), math.sin(0.7)
    dt = world.STEP_S
    got = np.array(
        [
            0.3 + dt * (c * tw.linear_x - s * tw.linear_y),
            -0.2 + dt * (s * tw.linear_x + c * tw.linear_y),
            float(world.wrap_angle(0.7 + dt * tw.angular_z)),
        ]
    )
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert (tw.linear_z, tw.angular_x, tw.angular_y) == (0, 0, 0)
