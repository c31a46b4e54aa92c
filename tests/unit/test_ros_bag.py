"""Replaying a rosbag2 (fusionrl.robot.ros.bag.replay) into a stand-in policy: the scans go through
the policy node's fusion, every recorded action is compared, a malformed scan is refused. The bag
is written with rosbags and read back with the mcap reader, an implementation of its own."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap import reader as mcap_reader
from mcap_ros2 import decoder as mcap_ros2_decoder
from rosbags import rosbag2, typesys

from fusionrl.robot.ros.bag import TOPICS, replay_bag, topic_of_key
from fusionrl.robot.ros.cdr import encode_laserscan, encode_uint8
from fusionrl.robot.ros.names import LASER_SCAN, topic_key
from fusionrl.robot.ros.scans import to_laserscan


def _scan(t: float, value: float) -> bytes:
    r = np.full(128, value, np.float32)
    return encode_laserscan(to_laserscan(r, capture_time_s=t, frame_id="f", scan_time_s=0.1))


def _policy(scans: np.ndarray, present: np.ndarray) -> int:
    return 1 if present[1] else 0


def _write_bag(path: Path) -> list[int]:
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    recorded = []
    with rosbag2.Writer(path, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, m.name, typestore=store) for t, m in TOPICS.items()}
        for k in range(10):
            t = 100.0 + 0.1 * k
            ns = int(t * 1e9)
            w.write(conns["/robot/scan"], ns + 1_000_000, _scan(t, 2.0))
            if k % 2 == 0:
                w.write(conns["/corner1/scan"], ns + 2_000_000, _scan(t, 1.0))
            w.write(conns["/corner2/scan"], ns + 2_500_000, _scan(t, 1.0)[:-4])  # cut short
            action = (1 if k % 2 == 0 else 0) if k != 5 else 4  # tick 5: recorded otherwise
            recorded.append(action)
            w.write(conns["/robot/action"], ns + 5_000_000, encode_uint8(action))
    return recorded


def test_replay_agrees_where_the_policy_would_and_refuses_what_the_node_would(
    tmp_path: Path,
) -> None:
    bag = tmp_path / "run"
    recorded = _write_bag(bag)
    report = replay_bag(bag, _policy)
    assert report["actions"] == 10 and report["agreeing"] == 9
    assert report["agreement"] == pytest.approx(0.9)
    assert report["disagreements"][0]["recorded"] == 4 and recorded[5] == 4
    assert report["refused"] == {"corner2.truncated": 10}
    assert report["scans"] == 15  # 10 robot, 5 corner 1


def test_the_bag_reads_back_with_the_mcap_reader(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    _write_bag(bag)
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1 and (bag / "metadata.yaml").is_file()
    with files[0].open("rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        got = [
            (ch.topic, schema.name, msg)
            for schema, ch, _, msg in reader.iter_decoded_messages(
                topics=["/robot/scan", "/robot/action"]
            )
        ]
    scans = [m for topic, _, m in got if topic == "/robot/scan"]
    assert len(scans) == 10 and scans[0].header.stamp.sec == 100
    assert all(np.allclose(s.ranges, 2.0) for s in scans)
    assert {name for topic, name, _ in got if topic == "/robot/action"} == {"std_msgs/msg/UInt8"}


def test_topic_of_key() -> None:
    assert topic_of_key(topic_key(3, "/corner2/scan", LASER_SCAN)) == "/corner2/scan"
    assert topic_of_key("3/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_x") == "/cmd_vel"
    assert topic_of_key("3/chatter/std_msgs::msg::dds_::String_/RIHS01_x") is None


def test_a_lockstep_scan_logged_after_its_action_is_in_that_actions_observation(
    tmp_path: Path,
) -> None:
    """Lock-step stamps are virtual (tick x 0.1 s); the recorder may hear a tick's corner scan
    after the policy's action on it. Replay puts it in that action's observation, and never a
    scan of the next tick."""
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    bag = tmp_path / "lockstep"
    wall_ns = 1_766_000_000 * 10**9
    with rosbag2.Writer(bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, m.name, typestore=store) for t, m in TOPICS.items()}
        for k in range(6):
            ns = wall_ns + k * 5_000_000
            w.write(conns["/robot/scan"], ns, _scan(0.1 * k, 2.0))
            if k % 2 == 0:  # corner 1 present on even ticks: its scan logged after the action
                w.write(conns["/robot/action"], ns + 1_000_000, encode_uint8(1))
                w.write(conns["/corner1/scan"], ns + 2_000_000, _scan(0.1 * k, 1.0))
            else:
                w.write(conns["/robot/action"], ns + 1_000_000, encode_uint8(0))
    report = replay_bag(bag, _policy)
    assert report["actions"] == 6 and report["agreement"] == 1.0, report
    assert report["scans"] == 9
