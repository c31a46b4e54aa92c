"""How rmw_zenoh names things on zenoh, pure: topic keys, liveliness tokens, QoS, attachments.

The facts come from rmw_zenoh's design document (``docs/design.md`` in ros2/rmw_zenoh, the
sections "Topic and Service name mapping to Zenoh key expressions", "Graph Cache" and
"Publishers") and its sources (``liveliness_utils.cpp``: the token layout, name mangling and
``qos_to_keyexpr``; ``qos.cpp``: the defaults that the QoS string leaves out;
``attachment_helpers.cpp``: the attachment). ``tests/unit/test_ros_names.py`` reproduces the
design document's own examples byte for byte.

- **Topic key**: ``<domain_id>/<fully qualified name without its leading slash>/<DDS type
  name>/<type hash>``, e.g. ``0/robot/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1...``.
- **Liveliness tokens** (discovery: ``ros2 node list``, ``ros2 topic list``), under the
  hermetic prefix ``@ros2_lv``: a node ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/
  <namespace>/<node>``, a publisher (``MP``) or subscription (``MS``) ``@ros2_lv/<domain>/<zid>/
  <nid>/<eid>/<kind>/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``, where every
  name is *mangled* (``/`` becomes ``%``; an empty enclave or the root namespace is ``%``).
- **QoS** in a token: ``R:D:H,depth:deadline_s,ns:lifespan_s,ns:liveliness,lease_s,ns``, each
  field empty when it equals rmw_zenoh's default (reliable, volatile, keep-last 42, infinite
  durations, automatic liveliness).
- **Attachment**, required on every sample, zenoh-ext serialized: the sequence number (i64 LE,
  from 1), the source timestamp (i64 LE, ns since the Unix epoch), the publisher GID as a
  sequence of 16 u8 (a LEB128 length byte, 16, then the bytes): 33 bytes. This positional form
  is rmw_zenoh's since ros2/rmw_zenoh#601 (April 2025); before it the three fields were each
  preceded by their name as a string (``sequence_number``, ``source_timestamp``,
  ``source_gid``), which :func:`decode_attachment` still reads.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

__all__ = [
    "CMD_VEL_QOS",
    "DEFAULT_QOS",
    "SENSOR_DATA_QOS",
    "Attachment",
    "AttachmentError",
    "MsgType",
    "Qos",
    "decode_attachment",
    "encode_attachment",
    "entity_gid",
    "entity_token",
    "mangle",
    "node_token",
    "topic_key",
]

LIVELINESS_PREFIX = "@ros2_lv"
GID_BYTES = 16

# rmw's enum values (rmw/types.h), as the QoS string carries them
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2


@dataclass(frozen=True)
class MsgType:
    """A ROS 2 message type: its name (``pkg/msg/Name``) and RIHS01 type hash (REP 2016)."""

    name: str
    hash: str

    @property
    def dds_name(self) -> str:
        """``sensor_msgs/msg/LaserScan`` -> ``sensor_msgs::msg::dds_::LaserScan_``."""
        pkg, kind, base = self.name.split("/")
        return f"{pkg}::{kind}::dds_::{base}_"


# The hashes as rosidl generates them (Iron and later; Humble sends "TypeHashNotSupported"),
# checked against rosbags' typestore in tests/unit/test_ros_names.py.
LASER_SCAN = MsgType(
    "sensor_msgs/msg/LaserScan",
    "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
)
TWIST = MsgType(
    "geometry_msgs/msg/Twist",
    "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
)
UINT8 = MsgType(
    "std_msgs/msg/UInt8",
    "RIHS01_6138bd83d8c3569cb80a667db03cfc1629f529fee79d944c39c34e352e72f010",
)


@dataclass(frozen=True)
class Qos:
    """The QoS fields a token carries; durations are rmw_zenoh's default (infinite)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42

    def keyexpr(self) -> str:
        """rmw_zenoh's compact form: a field equal to the default is left empty."""
        d = DEFAULT_QOS
        rel = "" if self.reliability == d.reliability else str(self.reliability)
        dur = "" if self.durability == d.durability else str(self.durability)
        his = "" if self.history == d.history else str(self.history)
        dep = "" if self.depth == d.depth else str(self.depth)
        return f"{rel}:{dur}:{his},{dep}:,:,:,,"


DEFAULT_QOS = Qos()
# rmw_qos_profile_sensor_data: best effort, volatile, keep last 5
SENSOR_DATA_QOS = Qos(reliability=BEST_EFFORT, durability=VOLATILE, history=KEEP_LAST, depth=5)
# what `ros2 topic pub` and rclcpp's default give a command topic: reliable, keep last 10
CMD_VEL_QOS = Qos(depth=10)


def mangle(name: str) -> str:
    """A name as a token chunk: every ``/`` becomes ``%`` (so ``/`` alone is ``%``)."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, topic: str, msgtype: MsgType, *, type_hash: str | None = None) -> str:
    """The data key of ``topic`` (fully qualified, e.g. ``/robot/scan``); ``type_hash="*"``
    matches any hash (a Humble publisher's ``TypeHashNotSupported`` too)."""
    name = topic.strip("/")
    if not name or "//" in name:
        raise ValueError(f"topic {topic!r} is not a fully qualified ROS name")
    return f"{domain_id}/{name}/{msgtype.dds_name}/{type_hash or msgtype.hash}"


def node_token(
    domain_id: int, zid: str, node_id: int, *, name: str, namespace: str = "/", enclave: str = "/"
) -> str:
    return "/".join(
        [
            LIVELINESS_PREFIX,
            str(domain_id),
            zid,
            str(node_id),
            str(node_id),
            "NN",
            mangle(enclave),
            mangle(namespace),
            mangle(name),
        ]
    )


def entity_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    *,
    kind: str,
    node: str,
    topic: str,
    msgtype: MsgType,
    qos: Qos,
    namespace: str = "/",
    enclave: str = "/",
) -> str:
    """The token of a publisher (``kind="MP"``) or a subscription (``"MS"``)."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind {kind!r}: MP (publisher) or MS (subscription)")
    return "/".join(
        [
            LIVELINESS_PREFIX,
            str(domain_id),
            zid,
            str(node_id),
            str(entity_id),
            kind,
            mangle(enclave),
            mangle(namespace),
            mangle(node),
            mangle(topic),
            msgtype.dds_name,
            msgtype.hash,
            qos.keyexpr(),
        ]
    )


def entity_gid(token: str, epoch: int) -> bytes:
    """A publisher's 16-byte GID: our process epoch (8 bytes LE, so a subscriber sees a restart)
    then 8 bytes of a hash of its token. rmw_zenoh hashes the whole token (XXH3-128); ROS tools
    treat a GID as opaque bytes."""
    return struct.pack("<Q", epoch) + hashlib.blake2b(token.encode(), digest_size=8).digest()


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    @property
    def epoch(self) -> int:
        """The GID's first 8 bytes as a number: the table's restart marker."""
        return int.from_bytes(self.gid[:8], "little")


class AttachmentError(ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


_POSITIONAL = struct.Struct("<qqB16s")


def encode_attachment(att: Attachment) -> bytes:
    if len(att.gid) != GID_BYTES:
        raise ValueError(f"a GID is {GID_BYTES} bytes, got {len(att.gid)}")
    return _POSITIONAL.pack(att.sequence_number, att.source_timestamp_ns, GID_BYTES, att.gid)


def _labelled(data: bytes) -> Attachment:
    """The pre-#601 form: (name, value) three times, each name a LEB128-sized string."""
    pos, fields = 0, {}
    for name, size in (("sequence_number", 8), ("source_timestamp", 8), ("source_gid", 17)):
        label = name.encode()
        if data[pos : pos + 1 + len(label)] != bytes([len(label)]) + label:
            raise AttachmentError("bad_attachment", f"no {name} at byte {pos}")
        pos += 1 + len(label)
        fields[name] = data[pos : pos + size]
        pos += size
    if pos != len(data) or fields["source_gid"][:1] != bytes([GID_BYTES]):
        raise AttachmentError("bad_attachment", f"{len(data)} bytes, a labelled one is {pos}")
    seq, stamp = struct.unpack("<qq", fields["sequence_number"] + fields["source_timestamp"])
    return Attachment(seq, stamp, fields["source_gid"][1:])


def decode_attachment(data: bytes | None) -> Attachment:
    """:class:`AttachmentError` ``no_attachment`` or ``bad_attachment`` (wrong size or GID
    length, a sequence number below 1, a negative timestamp)."""
    if data is None or len(data) == 0:
        raise AttachmentError("no_attachment", "rmw_zenoh requires an attachment on every sample")
    data = bytes(data)
    if len(data) == _POSITIONAL.size:
        seq, stamp, n, gid = _POSITIONAL.unpack(data)
        if n != GID_BYTES:
            raise AttachmentError("bad_attachment", f"a GID of {n} bytes, expected {GID_BYTES}")
        att = Attachment(seq, stamp, gid)
    elif data[:1] == b"\x0f" and data[1:16] == b"sequence_number":
        att = _labelled(data)
    else:
        raise AttachmentError("bad_attachment", f"{len(data)} bytes, expected {_POSITIONAL.size}")
    if att.sequence_number < 1 or att.source_timestamp_ns < 0:
        raise AttachmentError(
            "bad_attachment", f"seq {att.sequence_number}, timestamp {att.source_timestamp_ns}"
        )
    return att
