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
"""

from __future__ import annotations

import queue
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

__all__ = ["TOPICS", "record", "replay_bag", "topic_of_key"]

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
