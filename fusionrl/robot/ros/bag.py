"""Record a run's ROS 2 topics as a rosbag2 with MCAP storage, and replay a bag into a policy.

**Record** (:func:`record`, ``fusion robot record``): subscribes on zenoh to the three
``/<sensor>/scan`` topics, ``/cmd_vel`` and ``/robot/action`` of one ROS domain (any type hash)
and writes every sample's CDR bytes unchanged, stamped with its arrival time as ``ros2 bag
record`` does, into a rosbag2 directory (``metadata.yaml`` and one ``.mcap`` file) that ``ros2
bag play``, Foxglove and the ``mcap`` tools open. Written with ``rosbags`` (the ``ros`` extra).

**Replay** (:func:`replay_bag`, ``fusion robot replay``): reads a bag in arrival order, feeds the
scans to the policy node's own fusion (:class:`fusionrl.robot.fuse.SensorTable`), and at each
recorded ``/robot/action`` asks the policy for its action on what had arrived by then, fused at the
time the node decided: in a real-time recording (stamps and arrivals on one clock) the action's
arrival, but no later than the end of its tick's window (the tick's grid point plus ``wait_s``);
in a lock-step one (virtual stamps, one action per tick) the k-th action decided the k-th tick
the scans name, on that tick's scans and older ones by their stamps, at the tick's virtual
decision time (its grid point plus ``wait_s``): the recorder hears sensors and policy on
separate paths, and its log order is not the node's. The report counts how often the two
actions agree; a scan the live node refused is refused here too.

**Info** (:func:`bag_info`, ``fusion robot bag info``): what ``ros2 bag info`` says of a bag (its
files and their size, the storage, the duration, the first and last message's log time, and each
topic's type and message count), read from the messages themselves and checked against
``metadata.yaml``: a bag whose files cannot be read, or whose metadata disagrees with what its
storage holds, raises :class:`BagError` naming the file and what is wrong.
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fusionrl.core.config import ZenohConfig
from fusionrl.core.spec import SENSORS
from fusionrl.robot.fuse import Fused, SensorTable
from fusionrl.robot.ros.cdr import CdrError, decode_laserscan, decode_uint8
from fusionrl.robot.ros.names import LASER_SCAN, TWIST, UINT8, MsgType, topic_key
from fusionrl.robot.ros.scans import from_laserscan
from fusionrl.robot.ros.topics import (
    ACTION_TOPIC,
    CMD_VEL_TOPIC,
    SCAN_TOPICS,
    scan_subscription_key,
)
from fusionrl.robot.scan import Scan, ScanError

__all__ = ["TOPICS", "BagError", "bag_info", "record", "replay_bag", "topic_of_key"]

_VIRTUAL_S = 3600.0  # stamps this far from the arrivals are a lock-step run's virtual time

TOPICS: dict[str, MsgType] = {
    **{t: LASER_SCAN for t in SCAN_TOPICS.values()},
    CMD_VEL_TOPIC: TWIST,
    ACTION_TOPIC: UINT8,
}


def topic_of_key(key: str) -> str | None:
    """``7/corner1/scan/<type>/<hash>`` -> ``/corner1/scan``; None for a topic we do not record."""
    parts = key.split("/")
    topic = "/" + "/".join(parts[1:-2])
    return topic if len(parts) >= 4 and topic in TOPICS else None


def _typestore() -> Any:
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise RuntimeError("rosbag2 files need rosbags: pip install 'fusionrl[ros]'") from exc
    return get_typestore(Stores.ROS2_JAZZY)


def record(
    zenoh_cfg: ZenohConfig,
    *,
    domain_id: int,
    out: Path,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
) -> dict[str, int]:
    """Record until ``stop`` (or ``duration_s``); returns the messages written per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from fusionrl.core.lifecycle import stop_on_signals
    from fusionrl.core.session import open_session

    store = _typestore()
    stop = stop or threading.Event()
    stop_on_signals(stop)
    inbox: queue.Queue[tuple[str, int, bytes]] = queue.Queue(maxsize=4096)
    dropped = 0

    def on_sample(sample: Any) -> None:  # hand off only (docs/architecture.md, Callbacks)
        nonlocal dropped
        try:
            inbox.put_nowait((str(sample.key_expr), time.time_ns(), sample.payload.to_bytes()))
        except queue.Full:
            dropped += 1

    counts: Counter[str] = Counter()
    keys = [
        scan_subscription_key(domain_id),
        topic_key(domain_id, CMD_VEL_TOPIC, TWIST, type_hash="*"),
        topic_key(domain_id, ACTION_TOPIC, UINT8, type_hash="*"),
    ]
    deadline = None if duration_s is None else time.monotonic() + duration_s
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {
            topic: writer.add_connection(topic, t.name, typestore=store)
            for topic, t in TOPICS.items()
        }
        with open_session(zenoh_cfg) as session:
            subs = [session.declare_subscriber(k, on_sample) for k in keys]
            try:
                while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                    try:
                        key, t_ns, payload = inbox.get(timeout=0.1)
                    except queue.Empty:
                        continue
                    topic = topic_of_key(key)
                    if topic is None:
                        counts["unknown_topic"] += 1
                        continue
                    writer.write(conns[topic], t_ns, payload)
                    counts[topic] += 1
            finally:
                for sub in subs:
                    sub.undeclare()
        while not inbox.empty():  # what arrived before the subscribers closed
            key, t_ns, payload = inbox.get_nowait()
            if (topic := topic_of_key(key)) is not None:
                writer.write(conns[topic], t_ns, payload)
                counts[topic] += 1
    counts["dropped"] = dropped
    return dict(counts)


def _decision_s(arrival_s: float, newest_stamp_s: float, wait_s: float, tick_s: float) -> float:
    """When the node fused the observation behind an action that reached the recorder at
    ``arrival_s``: see the module docstring."""
    if abs(arrival_s - newest_stamp_s) > _VIRTUAL_S:
        return newest_stamp_s + wait_s
    window_end = np.floor(arrival_s / tick_s) * tick_s + wait_s
    return float(min(arrival_s, window_end))


_Entry = tuple[int, Scan | None, bytes]  # log time, a scan or None for an action, its CDR


def _ticks_of_lockstep(entries: list[_Entry], tick_s: float) -> list[int] | None:
    """A lock-step bag's ticks, one per recorded action in order, where the bag is one (virtual
    stamps far from the arrivals) and its scans' stamps name exactly as many ticks as it has
    actions (the robot's wired lidar sends one every tick); else None."""
    scans = [(t_ns, s) for t_ns, s, _ in entries if s is not None]
    n_actions = sum(1 for _, s, _ in entries if s is None)
    if not scans or not n_actions:
        return None
    gap = float(np.median([t_ns * 1e-9 - s.capture_time_s for t_ns, s in scans]))
    if abs(gap) <= _VIRTUAL_S:
        return None
    ticks = sorted({round(s.capture_time_s / tick_s) for _, s in scans})
    return ticks if len(ticks) == n_actions else None


def _lockstep_observations(
    entries: list[_Entry], ticks: list[int], table: SensorTable, *, tick_s: float, wait_s: float
) -> Iterator[tuple[int, bytes, Fused]]:
    """Lock-step: the k-th action decided tick ``ticks[k]`` on the scans of that tick and
    before, by their stamps. The recorder hears the sensors and the policy on separate paths,
    so the log order is not the node's: under load a tick's scans were logged after the action
    on them, even after the next action. A scan that a link delayed past the fusion window,
    which the live node took as absent, is in its own tick here (none is with loss, bursts or
    outages, which drop scans)."""
    scans = sorted((s.capture_time_s, i) for i, (_, s, _) in enumerate(entries) if s is not None)
    at = 0
    positions = [i for i, (_, s, _) in enumerate(entries) if s is None]
    for k, p in enumerate(positions):
        open_s = ticks[k] * tick_s
        while at < len(scans) and scans[at][0] <= open_s + tick_s / 2:
            table.offer(entries[scans[at][1]][1])  # type: ignore[arg-type]
            at += 1
        yield entries[p][0], entries[p][2], table.fuse(open_s + wait_s)


def _arrival_observations(
    entries: list[_Entry], table: SensorTable, *, tick_s: float, wait_s: float
) -> Iterator[tuple[int, bytes, Fused]]:
    """In arrival order: each action on what had arrived before it (module docstring)."""
    newest_stamp = -np.inf
    for t_ns, scan, data in entries:
        if scan is not None:
            table.offer(scan)
            newest_stamp = max(newest_stamp, scan.capture_time_s)
        elif np.isfinite(newest_stamp):  # an action before any scan: nothing to compare with
            yield t_ns, data, table.fuse(_decision_s(t_ns * 1e-9, newest_stamp, wait_s, tick_s))


def replay_bag(
    bag: Path,
    policy: Callable[[np.ndarray, np.ndarray], int],
    *,
    max_age_s: float = 0.1,
    wait_s: float = 0.05,
    tick_s: float = 0.1,
) -> dict[str, Any]:
    """Feed ``bag`` to ``policy``; the agreement with the recorded actions and the counts."""
    from rosbags.rosbag2 import Reader

    table = SensorTable(max_age_s=max_age_s)
    sensor_of_topic = {t: SENSORS.index(s) for s, t in SCAN_TOPICS.items()}
    refused: Counter[str] = Counter()
    entries: list[_Entry] = []
    with Reader(bag) as reader:
        conns = [
            c for c in reader.connections if c.topic in sensor_of_topic or c.topic == ACTION_TOPIC
        ]
        for n, (conn, t_ns, data) in enumerate(reader.messages(connections=conns)):
            if conn.topic == ACTION_TOPIC:
                entries.append((t_ns, None, data))
                continue
            index = sensor_of_topic[conn.topic]
            try:
                msg = decode_laserscan(data)
                entries.append((t_ns, Scan(index, n, 0, msg.stamp_s, from_laserscan(msg)), b""))
            except (CdrError, ScanError) as exc:
                refused[f"{SENSORS[index]}.{exc.reason}"] += 1
    scans = sum(1 for _, scan, _ in entries if scan is not None)
    lockstep = _ticks_of_lockstep(entries, tick_s)
    pairs = (
        _lockstep_observations(entries, lockstep, table, tick_s=tick_s, wait_s=wait_s)
        if lockstep is not None
        else _arrival_observations(entries, table, tick_s=tick_s, wait_s=wait_s)
    )
    actions = agree = 0
    disagreements: list[dict[str, Any]] = []
    for t_ns, data, fused in pairs:
        ours = int(policy(fused.scans, fused.present))
        recorded = decode_uint8(data)
        actions += 1
        agree += ours == recorded
        if ours != recorded and len(disagreements) < 20:
            disagreements.append({"log_time_ns": t_ns, "recorded": recorded, "replayed": ours})
    return {
        "bag": str(bag),
        "mode": "lockstep" if lockstep is not None else "arrival",
        "actions": actions,
        "agreeing": agree,
        "agreement": agree / actions if actions else None,
        "scans": scans,
        "refused": dict(refused),
        "disagreements": disagreements,
    }


class BagError(ValueError):
    """A bag that cannot be read: the message names the file and what is wrong with it."""


# What a damaged storage file raises inside rosbags (its ReaderError is added at the call).
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    KeyError,
    IndexError,
    TypeError,
    EOFError,
    struct.error,
    OverflowError,
    MemoryError,  # a damaged length field: rosbags reads that many bytes
)


def _reader_error() -> type[BaseException]:
    try:
        from rosbags.rosbag2 import ReaderError
    except ImportError as exc:
        raise RuntimeError("rosbag2 files need rosbags: pip install 'fusionrl[ros]'") from exc
    return ReaderError


def _scan_storage(path: Path) -> tuple[dict[str, Any], Counter[str], list[int]]:
    """Open ``path`` (a bag directory or one storage file) with rosbags and read every message:
    its metadata, the messages per topic, and the first and last log time (``[]`` if none)."""
    from rosbags.rosbag2 import Reader

    counts: Counter[str] = Counter()
    first: int | None = None
    last: int | None = None
    with Reader(path) as reader:
        meta: dict[str, Any] = {
            "message_count": reader.message_count,
            "start_ns": reader.start_time,
            "end_ns": reader.end_time,
            "ros_distro": reader.ros_distro,
            "compression": reader.compression_format,
            "topics": [
                {
                    "topic": c.topic,
                    "type": c.msgtype,
                    "count": c.msgcount,
                    "serialization_format": getattr(c.ext, "serialization_format", "cdr"),
                }
                for c in reader.connections
            ],
        }
        for conn, t_ns, _ in reader.messages():
            counts[conn.topic] += 1
            first = t_ns if first is None else min(first, t_ns)
            last = t_ns if last is None else max(last, t_ns)
    return meta, counts, [] if first is None or last is None else [first, last]


def _storage_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    return sorted(p for p in path.iterdir() if p.is_file() and p.suffix in (".mcap", ".db3"))


def _blame(path: Path, exc: BaseException) -> BagError:
    """The error of a bag that rosbags refused, naming the file at fault: the first storage file
    that does not open on its own, else the directory's metadata.yaml."""
    errors = (_reader_error(), *_READ_ERRORS)
    what = str(exc).strip() or type(exc).__name__
    if path.is_dir() and "missing" in what:
        return BagError(f"{path}: a storage file that metadata.yaml lists is missing ({what})")
    if path.is_dir():
        for storage in _storage_files(path):
            try:
                _scan_storage(storage)
            except errors as inner:
                return _storage_error(storage, inner)
        return BagError(f"{path / 'metadata.yaml'}: not a valid rosbag2 metadata file ({what})")
    return _storage_error(path, exc)


def _storage_error(path: Path, exc: BaseException) -> BagError:
    what = str(exc).strip() or type(exc).__name__
    if "end magic" in what or "truncated" in what.lower() or "seems to be empty" in what:
        return BagError(
            f"{path}: truncated: the file ends before its MCAP footer (the recorder did not "
            f"close it?) ({what})"
        )
    if "magic is invalid" in what:
        return BagError(f"{path}: not an MCAP file ({what})")
    return BagError(f"{path}: a damaged storage file ({what})")


def bag_info(path: Path) -> dict[str, Any]:
    """What ``ros2 bag info`` says of ``path``: a rosbag2 directory (``metadata.yaml`` and its
    storage files, as :func:`record` writes) or one ``.mcap`` file. Counts, duration and the
    first and last log time are read from the messages; a directory's ``metadata.yaml`` must
    agree with them. Raises :class:`BagError` naming the file and what is wrong."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError(
            f"{path}: no metadata.yaml, so not a rosbag2 directory (fusion robot record writes it "
            "when it stops; a recorder killed with SIGKILL leaves none)"
        )
    if path.is_file() and path.suffix not in (".mcap", ".db3"):
        raise BagError(f"{path}: not a bag (a rosbag2 directory, or an .mcap or .db3 file)")
    errors = (_reader_error(), *_READ_ERRORS)
    try:
        meta, counts, span = _scan_storage(path)
    except errors as exc:
        raise _blame(path, exc) from exc
    storage = ", ".join(str(p) for p in _storage_files(path))
    said = f"{path / 'metadata.yaml'} says" if path.is_dir() else "its summary says"
    for t in meta["topics"]:
        if t["count"] != counts[t["topic"]]:
            raise BagError(
                f"{storage}: holds {counts[t['topic']]} messages on {t['topic']}, {said} "
                f"{t['count']} (a damaged, truncated or edited bag)"
            )
    total = sum(counts.values())
    if meta["message_count"] != total:
        raise BagError(
            f"{storage}: holds {total} messages, {said} {meta['message_count']} (a damaged, "
            "truncated or edited bag)"
        )
    # rosbags: end_ns is one past the last message
    if span and (meta["start_ns"], meta["end_ns"] - 1) != (span[0], span[1]):
        raise BagError(
            f"{storage}: its messages span {span[0]}..{span[1]} ns, {said} "
            f"{meta['start_ns']}..{meta['end_ns'] - 1} ns (a damaged or edited bag)"
        )
    files: list[dict[str, Any]] = [
        {"path": str(p), "bytes": p.stat().st_size}
        for p in ([path] if path.is_file() else sorted(p for p in path.iterdir() if p.is_file()))
    ]
    start_ns: int | None = span[0] if span else None
    end_ns: int | None = span[1] if span else None
    return {
        "bag": str(path),
        "files": files,
        "size_bytes": sum(f["bytes"] for f in files),
        "storage": "sqlite3" if any(f["path"].endswith(".db3") for f in files) else "mcap",
        "ros_distro": meta["ros_distro"],
        "compression": meta["compression"],
        "messages": total,
        "start_ns": start_ns,
        "end_ns": end_ns,
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "topics": meta["topics"],
    }
