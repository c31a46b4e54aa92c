"""The policy node's ROS 2 intake (fusionrl.robot.policy_node._Inbox.on_ros_scan) with stand-in
samples: the topic names the lidar, the attachment's GID the publisher, and every refusal is
counted."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from fusionrl.robot.policy_node import _Inbox
from fusionrl.robot.ros.cdr import encode_laserscan
from fusionrl.robot.ros.names import LASER_SCAN, Attachment, encode_attachment, topic_key
from fusionrl.robot.ros.scans import to_laserscan


def _bytes(data: bytes | None) -> Any:
    return None if data is None else SimpleNamespace(to_bytes=lambda: data)


def _sample(topic: str, payload: bytes, attachment: bytes | None) -> Any:
    return SimpleNamespace(
        key_expr=topic_key(0, topic, LASER_SCAN),
        payload=_bytes(payload),
        attachment=_bytes(attachment),
    )


def test_ros_scans_are_taken_refused_or_ignored_by_topic() -> None:
    inbox = _Inbox(max_age_s=0.1)
    r = np.full(128, 1.5, np.float32)
    payload = encode_laserscan(to_laserscan(r, capture_time_s=3.0, frame_id="f", scan_time_s=0.1))
    att = encode_attachment(Attachment(4, 1, (9).to_bytes(8, "little") + bytes(8)))
    inbox.on_ros_scan(_sample("/corner1/scan", payload, att))
    inbox.on_ros_scan(_sample("/corner2/scan", payload, None))
    inbox.on_ros_scan(_sample("/corner2/scan", payload[:-4], att))
    inbox.on_ros_scan(_sample("/front/scan", payload, att))
    t = inbox.table
    assert t.accepted == [0, 1, 0]
    assert dict(t.rejected) == {"corner2.no_attachment": 1, "corner2.truncated": 1}
    assert inbox.unknown_keys == 1
    newest = t.newest(1)
    assert newest is not None and (newest.seq, newest.epoch, newest.capture_time_s) == (4, 9, 3.0)
    assert inbox.received[1] == (9, 4)  # lock-step's bookkeeping: (epoch, newest seq)
    fused = t.fuse(3.05)
    assert fused.present.tolist() == [False, True, False]
    np.testing.assert_array_equal(fused.scans[1], r)
