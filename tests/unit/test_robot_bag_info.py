"""``fusion robot bag info`` (fusionrl.robot.ros.bag.bag_info): a rosbag2 written with rosbags, as
``fusion robot record`` writes it, read back to its topics, counts, first and last message and
size on disk; a damaged, truncated or inconsistent bag refused with an error naming the file, exit
code 2 and no traceback. (tests/integration/test_robot_ros.py runs it on bags that the recorder
itself wrote from live topics.)"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags import rosbag2, typesys
from typer.testing import CliRunner

from fusionrl.app.cli import app
from fusionrl.robot.ros.bag import TOPICS, BagError, bag_info
from fusionrl.robot.ros.cdr import encode_laserscan, encode_twist, encode_uint8
from fusionrl.robot.ros.scans import to_laserscan
from fusionrl.robot.ros.topics import ACTION_TWISTS

T0_NS = 1_766_000_000 * 10**9 + 123_456_789
SENT = {"/robot/scan": 12, "/corner1/scan": 7, "/cmd_vel": 12, "/robot/action": 12}


def _scan(t: float) -> bytes:
    r = np.full(128, 1.5, np.float32)
    return encode_laserscan(to_laserscan(r, capture_time_s=t, frame_id="f", scan_time_s=0.1))


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bag of the recorder's five topics (one left empty), every message 0.1 s apart per
    tick: ticks 0..11, the last message at T0 + 1.1 s + 3 ms."""
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    path = tmp_path_factory.mktemp("bag") / "run"
    with rosbag2.Writer(path, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, m.name, typestore=store) for t, m in TOPICS.items()}
        for k in range(12):
            ns = T0_NS + k * 100_000_000
            w.write(conns["/robot/scan"], ns, _scan(0.1 * k))
            if k < 7:
                w.write(conns["/corner1/scan"], ns + 1_000_000, _scan(0.1 * k))
            w.write(conns["/cmd_vel"], ns + 2_000_000, encode_twist(ACTION_TWISTS[k % 7]))
            w.write(conns["/robot/action"], ns + 3_000_000, encode_uint8(k % 7))
    return path


def _info(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, ["robot", "bag", "info", *args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result.exit_code, result.stdout, result.stderr


def test_info_counts_what_was_written(bag: Path) -> None:
    info = bag_info(bag)
    counts = {t["topic"]: t["count"] for t in info["topics"]}
    assert counts == {**SENT, "/corner2/scan": 0}
    assert info["messages"] == sum(SENT.values()) == 43
    assert info["start_ns"] == T0_NS
    assert info["end_ns"] == T0_NS + 11 * 100_000_000 + 3_000_000
    assert info["duration_s"] == pytest.approx(1.103)
    types = {t["topic"]: t["type"] for t in info["topics"]}
    assert types["/cmd_vel"] == "geometry_msgs/msg/Twist"
    assert types["/robot/scan"] == "sensor_msgs/msg/LaserScan"
    assert types["/robot/action"] == "std_msgs/msg/UInt8"
    on_disk = {str(p): p.stat().st_size for p in bag.iterdir()}
    assert {f["path"]: f["bytes"] for f in info["files"]} == on_disk
    assert info["size_bytes"] == sum(on_disk.values()) and info["storage"] == "mcap"
    # the storage file alone reads the same
    (mcap,) = bag.glob("*.mcap")
    alone = bag_info(mcap)
    assert alone["topics"] == info["topics"] and alone["start_ns"] == T0_NS


def test_the_text_says_what_the_json_says(bag: Path) -> None:
    code, out, _ = _info(str(bag), "--json")
    assert code == 0
    info = json.loads(out)
    assert info == json.loads(json.dumps(bag_info(bag)))
    code, text, _ = _info(str(bag))
    assert code == 0
    fields = dict(line.split(":", 1) for line in text.splitlines() if not line[0].isspace())
    (mcap,) = bag.glob("*.mcap")
    assert fields["Files"].strip() == str(mcap)
    assert fields["Messages"].strip() == "43"
    assert fields["Duration"].strip() == "1.103000000s"
    assert fields["Start"].strip().endswith(f"({T0_NS // 10**9}.123456789)")
    assert fields["End"].strip().endswith(f"({T0_NS // 10**9 + 1}.226456789)")
    assert fields["Storage id"].strip() == "mcap"
    size_kib = info["size_bytes"] / 1024
    assert fields["Bag size"].strip() == f"{size_kib:.1f} KiB"
    topics = [line.split("Topic: ")[1] for line in text.splitlines() if "Topic: " in line]
    assert topics[0] == (
        "/robot/scan | Type: sensor_msgs/msg/LaserScan | Count: 12 | Serialization Format: cdr"
    )
    assert len(topics) == 5 and "/corner2/scan | Type: sensor_msgs/msg/LaserScan | Count: 0" in (
        " ".join(topics)
    )


def _copy(bag: Path, tmp_path: Path) -> tuple[Path, Path]:
    dest = tmp_path / "copy"
    shutil.copytree(bag, dest)
    (mcap,) = dest.glob("*.mcap")
    return dest, mcap


def _refused(path: Path, *named: str) -> str:
    """``bag info`` on ``path`` exits 2 with one line on stderr naming each of ``named``."""
    code, out, err = _info(str(path))
    assert code == 2 and out == "", (code, out, err)
    assert err.startswith("error: ") and "Traceback" not in err, err
    for text in named:
        assert text in err, (text, err)
    with pytest.raises(BagError):
        bag_info(path)
    return err


@pytest.mark.parametrize("keep", [0.5, 0.98])
def test_a_truncated_bag_is_refused_naming_its_file(bag: Path, tmp_path: Path, keep: float) -> None:
    copy, mcap = _copy(bag, tmp_path)
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * keep)])
    _refused(copy, str(mcap), "truncated")


def test_an_empty_or_foreign_storage_file_is_refused(bag: Path, tmp_path: Path) -> None:
    copy, mcap = _copy(bag, tmp_path)
    mcap.write_bytes(b"")
    _refused(copy, str(mcap), "truncated")
    mcap.write_bytes(b"PK\x03\x04 not an mcap file at all" * 40)
    _refused(copy, str(mcap), "not an MCAP file")


def test_metadata_that_disagrees_with_the_storage_is_refused(bag: Path, tmp_path: Path) -> None:
    copy, mcap = _copy(bag, tmp_path)
    meta = copy / "metadata.yaml"
    text = meta.read_text()
    edited = text.replace("message_count: 7\n", "message_count: 9\n", 1)
    assert edited != text
    meta.write_text(edited)
    _refused(copy, str(mcap), "holds 7 messages on /corner1/scan", "says 9")


def test_a_bag_without_metadata_or_with_bad_metadata_is_refused(bag: Path, tmp_path: Path) -> None:
    copy, mcap = _copy(bag, tmp_path)
    meta = copy / "metadata.yaml"
    meta.write_text("rosbag2_bagfile_information: [not, a, mapping")
    _refused(copy, str(meta), "not a valid rosbag2 metadata file")
    meta.write_text("")
    _refused(copy, str(meta))
    meta.unlink()
    _refused(copy, str(copy), "no metadata.yaml")
    shutil.copy(bag / "metadata.yaml", meta)
    mcap.unlink()
    _refused(copy, str(copy), "missing", mcap.name)


def test_a_path_that_is_no_bag_is_refused(tmp_path: Path) -> None:
    _refused(tmp_path / "nowhere", str(tmp_path / "nowhere"), "no such file")
    notes = tmp_path / "notes.txt"
    notes.write_text("hello")
    _refused(notes, str(notes), "not a bag")
