"""Fusion of what arrived (fusionrl.robot.fuse), the messages (fusionrl.robot.scan), and the policy
node's lock-step bookkeeping: pure logic, no zenoh."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from fusionrl.robot.fuse import SensorTable
from fusionrl.robot.scan import (
    NO_SEQ,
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


def _scan(sensor: int, t: float, *, seq: int = 0, epoch: int = 7, value: float = 1.0) -> Scan:
    return Scan(sensor, seq, epoch, t, np.full(128, value, dtype=np.float32))


def test_nothing_arrived_is_all_absent() -> None:
    fused = SensorTable(max_age_s=0.1).fuse(5.0)
    assert not fused.present.any() and (fused.scans == 0).all()
    assert np.isinf(fused.ages_s).all() and np.isnan(fused.capture_s).all()


def test_a_scan_is_present_until_it_is_older_than_the_deadline() -> None:
    table = SensorTable(max_age_s=0.1)
    for i in range(3):
        assert table.offer(_scan(i, 10.0, value=i + 1.0))
    fused = table.fuse(10.05)
    assert fused.present.tolist() == [True, True, True]
    assert fused.scans[:, 0].tolist() == [1.0, 2.0, 3.0]
    assert fused.ages_s == pytest.approx([0.05] * 3)
    table.offer(_scan(0, 10.1, seq=1, value=9.0))  # only the robot's lidar goes on
    fused = table.fuse(10.15)
    assert fused.present.tolist() == [True, False, False]
    assert fused.scans[0, 0] == 9.0 and (fused.scans[1:] == 0).all()  # absent rows are zeros
    assert fused.ages_s[1] == pytest.approx(0.15)


def test_an_overtaken_scan_is_not_used() -> None:
    table = SensorTable(max_age_s=0.1)
    table.offer(_scan(1, 2.0, seq=5, value=5.0))
    assert not table.offer(_scan(1, 1.9, seq=4, value=4.0))  # jitter: the older one comes later
    assert table.overtaken[1] == 1 and table.fuse(2.0).scans[1, 0] == 5.0


def test_a_restarted_node_is_used_again_at_once() -> None:
    table = SensorTable(max_age_s=0.1)
    table.offer(_scan(2, 1.0, seq=400, epoch=1))
    assert not table.fuse(3.0).present[2]  # it went silent
    assert table.offer(_scan(2, 3.0, seq=0, epoch=2))  # back, counting from 0 again
    assert table.fuse(3.02).present[2] and table.restarts[2] == 1


def test_a_tick_is_complete_when_every_lidar_has_a_scan_of_it() -> None:
    table = SensorTable(max_age_s=0.1)
    table.offer(_scan(0, 1.0))
    table.offer(_scan(1, 1.0))
    assert not table.complete(0.95)
    table.offer(_scan(2, 0.9))
    assert not table.complete(0.95)  # corner 2's scan is of the last tick
    table.offer(_scan(2, 1.0))
    assert table.complete(0.95)
    table.reject(1, "bad_value")
    table.reject(1, "bad_value")
    assert table.rejected == {"corner1.bad_value": 2}


def test_a_scan_round_trips() -> None:
    ranges = np.linspace(0, 5.6, 128, dtype=np.float32)
    ranges[3] = 0.0  # no echo
    ranges[4] = 0.02
    data = encode_scan(Scan(1, 42, 2**63 + 5, 1_765_000_000.125, ranges))
    assert len(data) == 50 + 4 * 128
    got = decode_scan(data, expect_sensor=1)
    assert (got.sensor, got.seq, got.epoch, got.capture_time_s) == (
        1,
        42,
        2**63 + 5,
        1_765_000_000.125,
    )
    assert np.array_equal(got.ranges, ranges)


def _bad(mutate) -> bytes:
    ranges = np.ones(128, dtype=np.float32)
    head = bytearray(encode_scan(Scan(0, 1, 1, 1.0, ranges)))
    return bytes(mutate(head, ranges))


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"FSCN", "truncated"),
        (_bad(lambda h, r: b"XXXX" + h[4:]), "bad_magic"),
        (_bad(lambda h, r: h[:4] + struct.pack("<H", 2) + h[6:]), "bad_version"),
        (_bad(lambda h, r: h[:6] + b"\x05" + h[7:]), "bad_sensor"),
        (_bad(lambda h, r: h[:7] + b"\x01" + h[8:]), "bad_flags"),
        (encode_scan(Scan(0, 1, 1, 1.0, np.ones(64, np.float32))), "bad_shape"),
        (_bad(lambda h, r: h + b"\x00\x00\x00\x00"), "bad_size"),
        (_bad(lambda h, r: h[:34] + struct.pack("<f", 0.0) + h[38:]), "bad_geometry"),
        (_bad(lambda h, r: h[:26] + struct.pack("<d", math.nan) + h[34:]), "bad_time"),
    ],
)
def test_malformed_scans_are_refused_with_their_reason(data: bytes, reason: str) -> None:
    with pytest.raises(ScanError) as err:
        decode_scan(data, expect_sensor=0)
    assert err.value.reason == reason


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (math.nan, "bad_value"),
        (math.inf, "bad_value"),
        (-1.0, "bad_range"),
        (7.0, "bad_range"),
        (0.01, "bad_range"),
    ],
)
def test_a_scan_with_a_bad_range_is_refused(value: float, reason: str) -> None:
    ranges = np.ones(128, dtype=np.float32)
    ranges[17] = value
    with pytest.raises(ScanError) as err:
        decode_scan(encode_scan(Scan(2, 0, 0, 1.0, ranges)))
    assert err.value.reason == reason
    with pytest.raises(ScanError, match="bad_sensor"):  # corner 2's scan on corner 1's key
        decode_scan(encode_scan(Scan(2, 0, 0, 1.0, np.ones(128, np.float32))), expect_sensor=1)


def test_actions_and_clock_marks_round_trip() -> None:
    msg = ActionMessage(6, (True, False, True), 12345, 1.5, 1.503, 0.0004)
    got = decode_action(encode_action(msg))
    assert (got.action, got.present, got.tick) == (6, (True, False, True), 12345)
    assert got.inference_s == pytest.approx(0.0004)
    with pytest.raises(ScanError, match="bad_size"):
        decode_action(encode_action(msg)[:-1])
    assert decode_clock(encode_clock(9, 3, NO_SEQ)) == (9, 3, NO_SEQ)


def _sample(key: str, payload: bytes) -> SimpleNamespace:
    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload))


def test_lockstep_a_tick_passes_when_the_mark_and_its_scans_are_in() -> None:
    from fusionrl.robot.policy_node import _Inbox

    inbox = _Inbox(max_age_s=0.1)
    key = "fusion/r/robot/{}/corner1"
    assert not inbox.tick_passed(1, 4)
    inbox.on_clock(_sample(key.format("clock"), encode_clock(4, 77, 10)))
    assert not inbox.tick_passed(1, 4)  # seq 10 was sent before the mark: not here yet
    inbox.on_scan(_sample(key.format("scan"), encode_scan(_scan(1, 0.4, seq=10, epoch=77))))
    assert inbox.tick_passed(1, 4) and not inbox.tick_passed(1, 5)
    inbox.on_clock(_sample(key.format("clock"), encode_clock(5, 77, 10)))  # lost: nothing new
    assert inbox.tick_passed(1, 5)
    bad = encode_scan(_scan(1, 0.5, seq=11, epoch=77, value=math.nan))
    inbox.on_scan(_sample(key.format("scan"), bad))
    assert inbox.table.rejected == {"corner1.bad_value": 1}
    inbox.on_scan(_sample("fusion/r/robot/scan/lidar9", bad))
    assert inbox.unknown_keys == 1
