"""A sensor node: one lidar's scans at 10 Hz on ``robot/scan/<sensor>`` (``fusion robot sensor``).

Where the scans come from: on the robot, the node would read its Hokuyo (SCIP 2.0 over USB) and
downsample to 128 beams. Behind the simulator, the **plant owns the simulation** and publishes
each lidar's raw frame, stamped with its capture time, on the local key
``robot/frame/<sensor>`` (the stand-in for the device's USB port); the node takes each frame
as its driver would take a reading, numbers it with its own sequence and epoch, and publishes
it. So the plant decides what every lidar sees and when, and the node is the same process,
with the same output, that runs on the Raspberry Pi.

A corner node sends through its WiFi link (:class:`fusionrl.robot.link.Link`): a lost scan is never
published, a delayed one waits in a :class:`fusionrl.robot.link.DelayLine` until its arrival time.
The link runs here, on the sending side of the radio, so that what the policy node receives is what
it would receive over WiFi. The robot's own lidar is wired: no link.

In lock-step mode time is virtual (tick t is t x tick_s): after each frame the node publishes
the scans due by that tick's decision time (t x tick_s + wait_s) and then a clock mark on
``robot/clock/<sensor>``, so the policy node knows the tick has passed here without waiting on a
wall clock.

With ``wire = "ros2"`` (``--wire ros2``) the scan goes out as a ROS 2 ``sensor_msgs/msg/LaserScan``
on ``/<sensor>/scan`` the way rmw_zenoh carries it (fusionrl/robot/ros/: the key, the attachment,
the node's liveliness tokens); the link model, the clock marks and everything else stay the same.
"""

from __future__ import annotations

import logging
import queue
import secrets
import threading
import time
from typing import Any

import numpy as np

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.spec import SENSORS
from fusionrl.robot.bus import declare_publisher
from fusionrl.robot.config import RobotConfig
from fusionrl.robot.link import DelayLine, Link
from fusionrl.robot.scan import NO_SEQ, Scan, ScanError, decode_scan, encode_clock, encode_scan

__all__ = ["run_sensor_node"]

log = logging.getLogger(__name__)


def link_for(config: RobotConfig, sensor: str) -> Link | None:
    """The sensor's link model, seeded by (seed, sensor): None for the wired robot lidar."""
    if sensor not in config.links:
        return None
    index = SENSORS.index(sensor)
    rng = np.random.default_rng([config.seed, index])
    return Link(config.links[sensor], rng, start_s=0.0 if config.lockstep else time.time())


def run_sensor_node(
    zenoh_cfg: ZenohConfig,
    config: RobotConfig,
    *,
    sensor: str,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Republish the plant's frames of ``sensor`` as scans until stopped; returns the counts."""
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer

    if sensor not in SENSORS:
        raise ValueError(f"--sensor {sensor!r}: choose one of {', '.join(SENSORS)}")
    stop = stop or threading.Event()
    stop_on_signals(stop)
    index = SENSORS.index(sensor)
    keys = Keys(zenoh_cfg.run)
    link = link_for(config, sensor)
    line = DelayLine()
    epoch = secrets.randbits(64)
    frames: queue.Queue[bytes] = queue.Queue(maxsize=64)
    counts = {"frames": 0, "published": 0, "bad_frames": 0, "frames_dropped": 0}
    last_sent = NO_SEQ  # the newest seq put on the wire (NO_SEQ: none yet)
    seq = 0  # the next scan's number (from the wire's first_seq once it is open)

    def on_frame(sample: Any) -> None:  # hand off only (docs/architecture.md, Callbacks)
        try:
            frames.put_nowait(sample.payload.to_bytes())
        except queue.Full:
            counts["frames_dropped"] += 1

    with open_session(zenoh_cfg) as session:
        out = _open_wire(session, keys, config, sensor=sensor, epoch=epoch)
        seq = out.first_seq
        clock_pub = (
            declare_publisher(session, keys.robot_clock(sensor), lockstep=True)
            if config.lockstep
            else None
        )
        sub = session.declare_subscriber(keys.robot_frame(sensor), on_frame)
        announcer = Announcer(session, keys, role="sensor", ident=sensor)

        def publish(item: tuple[int, bytes]) -> None:
            nonlocal last_sent
            out.put(item[0], item[1])
            counts["published"] += 1
            last_sent = item[0] if last_sent == NO_SEQ else max(last_sent, item[0])

        try:
            while not stop.is_set():
                if not config.lockstep:
                    for item in line.due(time.time()):
                        publish(item)
                    nxt = line.next_s()
                    wait = 0.2 if nxt is None else min(0.2, max(0.0, nxt - time.time()))
                else:
                    wait = 0.2
                if announcer.due(config.stats_period_s):
                    announcer.publish(_record(counts, link, line))
                try:
                    raw = frames.get(timeout=wait)
                except queue.Empty:
                    continue
                try:
                    frame = decode_scan(raw, expect_sensor=index)
                except ScanError as exc:
                    counts["bad_frames"] += 1
                    log.warning("%s: bad frame from the plant: %s", sensor, exc)
                    continue
                counts["frames"] += 1
                scan = Scan(index, seq, epoch, frame.capture_time_s, frame.ranges)
                arrival = frame.capture_time_s if link is None else link.send(frame.capture_time_s)
                if arrival is not None:
                    line.put(arrival, (seq, out.encode(scan)))
                seq += 1
                if clock_pub is not None:
                    # everything that arrives by this tick's decision time, then the tick's mark
                    for item in line.due(frame.capture_time_s + config.wait_s):
                        publish(item)
                    clock_pub.put(encode_clock(frame.seq, epoch, last_sent))
                else:
                    for item in line.due(time.time()):
                        publish(item)
        finally:
            announcer.close()
            sub.undeclare()
            out.close()
            if clock_pub is not None:
                clock_pub.undeclare()
    return {**counts, **({} if link is None else link.counts)}


class _FusionWire:
    """Our own scan message (fusionrl/robot/scan.py) on ``robot/scan/<sensor>``."""

    first_seq = 0

    def __init__(self, session: Any, keys: Keys, sensor: str, *, lockstep: bool) -> None:
        self._pub = declare_publisher(session, keys.robot_scan(sensor), lockstep=lockstep)

    def encode(self, scan: Scan) -> bytes:
        return encode_scan(scan)

    def put(self, seq: int, payload: bytes) -> None:
        self._pub.put(payload)

    def close(self) -> None:
        self._pub.undeclare()


def _open_wire(session: Any, keys: Keys, config: RobotConfig, *, sensor: str, epoch: int) -> Any:
    """Where the scans go: ours (``wire = "fusion"``) or a ROS 2 LaserScan topic (``"ros2"``,
    fusionrl/robot/ros/nodes.py); both take ``encode(scan)``, ``put(seq, payload)`` and
    ``close()``."""
    if config.wire == "ros2":
        from fusionrl.robot.ros.nodes import RosScanOut

        return RosScanOut(session, config, sensor=sensor, epoch=epoch)
    return _FusionWire(session, keys, sensor, lockstep=config.lockstep)


def _record(counts: dict[str, int], link: Link | None, line: DelayLine) -> dict[str, Any]:
    rec: dict[str, Any] = {f"sensor/{k}": v for k, v in counts.items()}
    if link is not None:
        for k, v in link.counts.items():
            rec[f"sensor/link_{k}"] = v
    rec["sensor/in_flight"] = len(line)
    return rec
