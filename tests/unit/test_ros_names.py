"""rmw_zenoh's names (fusionrl.robot.ros.names): its design document's examples byte for byte, the
type hashes against rosbags, the attachment against zenoh-ext's own serializer."""

from __future__ import annotations

import struct

import pytest
import zenoh.ext as ext
from rosbags import typesys

from fusionrl.robot.ros.names import (
    LASER_SCAN,
    TWIST,
    UINT8,
    Attachment,
    AttachmentError,
    MsgType,
    Qos,
    decode_attachment,
    encode_attachment,
    entity_gid,
    entity_token,
    node_token,
    topic_key,
)
from fusionrl.robot.ros.topics import scan_subscription_key, sensor_of_key

STRING = MsgType(
    "std_msgs/msg/String",
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
)
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"


def test_topic_keys_of_the_design_document() -> None:
    assert topic_key(0, "/chatter", STRING) == (
        "0/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert topic_key(0, "/robot1/chatter", STRING) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    srv = MsgType("example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH)
    assert topic_key(2, "/add_two_ints", srv) == (
        f"2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{ADD_TWO_INTS_HASH}"
    )
    with pytest.raises(ValueError, match="fully qualified"):
        topic_key(0, "/", STRING)


def test_liveliness_tokens_of_the_design_document() -> None:
    assert node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, name="listener") == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    )
    sub = entity_token(
        2,
        "aac3178e146ba6f1fc6e6a4085e77f21",
        0,
        10,
        kind="MS",
        node="listener",
        topic="/chatter",
        msgtype=STRING,
        qos=Qos(depth=10),
    )
    assert sub == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        "std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
    )
    pub = entity_token(
        2,
        "8b20917502ee955ac4476e0266340d5c",
        0,
        10,
        kind="MP",
        node="talker",
        topic="/chatter",
        msgtype=STRING,
        qos=Qos(depth=7),
    )
    assert pub == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        "std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
    )
    with pytest.raises(ValueError, match="MP"):
        entity_token(0, "z", 0, 1, kind="SS", node="n", topic="/t", msgtype=STRING, qos=Qos())


def test_qos_strings_leave_out_the_defaults() -> None:
    assert Qos().keyexpr() == "::,:,:,:,,"
    # the sensor-data profile: best effort (2), volatile (the default), keep last 5
    assert Qos(reliability=2, depth=5).keyexpr() == "2::,5:,:,:,,"
    # the old comment's example: best effort, transient local, keep all, depth 10
    assert Qos(reliability=2, durability=1, history=2, depth=10).keyexpr() == "2:1:2,10:,:,:,,"


def test_our_scan_topic_and_the_policys_subscription() -> None:
    key = topic_key(0, "/corner1/scan", LASER_SCAN)
    assert key == f"0/corner1/scan/sensor_msgs::msg::dds_::LaserScan_/{LASER_SCAN.hash}"
    assert scan_subscription_key(0) == "0/*/scan/sensor_msgs::msg::dds_::LaserScan_/*"
    assert sensor_of_key(key) == 1
    assert (
        sensor_of_key("0/robot/scan/sensor_msgs::msg::dds_::LaserScan_/TypeHashNotSupported") == 0
    )
    assert sensor_of_key("0/front/scan/sensor_msgs::msg::dds_::LaserScan_/x") is None


def test_type_hashes_equal_rosbags() -> None:
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    for t in (LASER_SCAN, TWIST, UINT8, STRING):
        assert store.hash_rihs01(t.name) == t.hash, t.name
    assert TWIST.dds_name == "geometry_msgs::msg::dds_::Twist_"


def test_attachment_equals_zenoh_ext_serializer() -> None:
    gid = bytes(range(16))
    att = Attachment(sequence_number=7, source_timestamp_ns=1_766_000_000_123_456_789, gid=gid)
    ours = encode_attachment(att)
    theirs = ext.z_serialize((ext.Int64(7), ext.Int64(1_766_000_000_123_456_789), gid))
    assert ours == theirs.to_bytes()
    assert len(ours) == 33 and ours[16] == 16  # the design document: 8 + 8 + 1 + 16 bytes
    assert decode_attachment(ours) == att
    # and zenoh-ext reads ours back
    seq, stamp, back = ext.z_deserialize(tuple[ext.Int64, ext.Int64, bytes], theirs)  # type: ignore[name-defined]
    assert (seq, stamp, back) == (7, 1_766_000_000_123_456_789, gid)


def test_the_labelled_attachment_before_rmw_zenoh_601_is_read() -> None:
    gid = bytes(range(16, 32))
    old = ext.z_serialize(
        (
            "sequence_number",
            ext.Int64(3),
            "source_timestamp",
            ext.Int64(99),
            "source_gid",
            gid,
        )
    ).to_bytes()
    assert decode_attachment(old) == Attachment(3, 99, gid)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (None, "no_attachment"),
        (b"", "no_attachment"),
        (b"\x00" * 32, "bad_attachment"),
        (struct.pack("<qqB16s", 1, 5, 15, bytes(16)), "bad_attachment"),
        (struct.pack("<qqB16s", 0, 5, 16, bytes(16)), "bad_attachment"),  # seq counts from 1
        (struct.pack("<qqB16s", 1, -1, 16, bytes(16)), "bad_attachment"),
        (b"\x0fsequence_number" + bytes(8), "bad_attachment"),
    ],
    ids=["none", "empty", "short", "gid_15", "seq_0", "negative_time", "labelled_short"],
)
def test_a_missing_or_bad_attachment_is_refused(data: bytes | None, reason: str) -> None:
    with pytest.raises(AttachmentError) as err:
        decode_attachment(data)
    assert err.value.reason == reason


def test_gid_carries_the_epoch_and_differs_per_entity() -> None:
    a = entity_gid("@ros2_lv/0/z/0/1/MP/%/%/n/%a/T/H/::,:,:,:,,", 5)
    b = entity_gid("@ros2_lv/0/z/0/2/MP/%/%/n/%b/T/H/::,:,:,:,,", 5)
    assert len(a) == 16 and a != b and a[:8] == b[:8]
    assert Attachment(1, 0, a).epoch == 5
