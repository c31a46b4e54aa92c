"""The policy node: the robot's onboard computer (``fusion robot policy``).

It subscribes to the three lidars' scans (``robot/scan/*``) and, at every 100 ms tick, fuses
what it has (:class:`fusionrl.robot.fuse.SensorTable`: a scan at most ``max_age_s`` old is present,
an older or missing one absent), runs the network (:mod:`fusionrl.robot.inference`) and publishes
the action on ``robot/action``. It never waits on a sensor for longer than the tick's fusion window.

**Real-time mode.** Ticks open on the shared wall clock's 100 ms grid (tick k at k x tick_s,
the same grid the plant captures on). The node waits until each lidar either has a scan of this
tick or has passed its own deadline, and decides with what it has. With ``deadline =
"adaptive"`` (the default) a lidar's deadline is learned from its recent arrivals after each
tick's first scan (:class:`fusionrl.robot.deadline.LinkDeadlines`: a high quantile plus a margin, at
most ``wait_s`` after the opening; a lidar silent for a second is not waited for), so a lost
scan costs a few milliseconds; with ``"fixed"`` it is ``wait_s`` for every lidar. Either
way a dead, silent or lossy sensor costs at most ``wait_s`` of latency and is absent, never a
stall. A decision that overruns into the next tick's window skips that tick (counted as missed).

**Lock-step mode.** Time is virtual. Tick t is decided when every sensor node that holds a
liveliness token has marked tick t on ``robot/clock/<sensor>`` and the scans it sent by then
have arrived; a node that dies loses its token within milliseconds (docs/architecture.md,
Reconnects and liveliness) and is no longer waited for; a node alive but silent is waited for
at most ``clock_guard_s`` of wall time (counted). Ages are taken at t x tick_s + wait_s.

Malformed scans (:class:`fusionrl.robot.scan.ScanError`: wrong shape, NaN, out of range, ...) are
counted per sensor and reason and never used. Stats on ``stats/policy/<id>`` (docs/robot.md).

With ``wire = "ros2"`` the node hears ROS 2 LaserScans from any publisher the rmw_zenoh way
(:mod:`fusionrl.robot.ros.topics`: a missing or bad attachment is one more refusal reason, a foreign
geometry is resampled) and says each tick's command as a Twist on ``/cmd_vel`` and the action on
``/robot/action``, beside ``robot/action`` for the plant
(:class:`fusionrl.robot.ros.nodes.RosCommands`). In real time it also checks each scan's stamp
against its arrival (:mod:`fusionrl.robot.stamps`).
"""

from __future__ import annotations

import json
import logging
import math
import secrets
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.spec import SENSORS
from fusionrl.robot.bus import declare_publisher
from fusionrl.robot.config import RobotConfig
from fusionrl.robot.deadline import LinkDeadlines
from fusionrl.robot.fuse import Fused, SensorTable
from fusionrl.robot.inference import RobotPolicy, load_policy
from fusionrl.robot.scan import (
    NO_SEQ,
    ActionMessage,
    Scan,
    ScanError,
    decode_clock,
    decode_scan,
    encode_action,
)
from fusionrl.robot.stamps import StampCheck
from fusionrl.robot.trace import TickTrace

if TYPE_CHECKING:
    from fusionrl.core.stats import Members

__all__ = ["run_policy_node"]

log = logging.getLogger(__name__)

CLOCK_GUARD_S = 2.0  # lock-step: the longest wall-clock wait for a live but silent node


class _Inbox:
    """What the subscriber callbacks hand over, under one condition variable."""

    def __init__(
        self,
        max_age_s: float,
        *,
        stamps: StampCheck | None = None,
        deadlines: LinkDeadlines | None = None,
        trace: TickTrace | None = None,
    ) -> None:
        self.cond = threading.Condition()
        self.table = SensorTable(max_age_s=max_age_s)
        self.stamps = stamps  # real time: each scan's stamp against its arrival (clocks)
        self.deadlines = deadlines  # real time: each lidar's fusion deadline
        self.trace = trace  # real time, robot.trace_path: every tick's arrivals and decision
        self.received: dict[int, tuple[int, int]] = {}  # sensor -> (epoch, newest seq)
        self.clocks: dict[int, tuple[int, int, int]] = {}  # sensor -> (tick, epoch, last seq)
        self.unknown_keys = 0

    def _sensor(self, sample: Any) -> int | None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if name not in SENSORS:
            with self.cond:
                self.unknown_keys += 1
            return None
        return SENSORS.index(name)

    def on_scan(self, sample: Any) -> None:
        index = self._sensor(sample)
        if index is None:
            return
        try:
            scan = decode_scan(sample.payload.to_bytes(), expect_sensor=index)
        except ScanError as exc:
            with self.cond:
                self.table.reject(index, exc.reason)
            return
        self._accept(scan)

    def on_ros_scan(self, sample: Any) -> None:
        """A ROS 2 LaserScan (``wire = "ros2"``): the topic says which lidar; a sample without
        a valid attachment, or that is no LaserScan, is counted by reason and dropped."""
        from fusionrl.robot.ros.topics import decode_ros_scan, sensor_of_key

        index = sensor_of_key(str(sample.key_expr))
        if index is None:
            with self.cond:
                self.unknown_keys += 1
            return
        att = sample.attachment
        try:
            scan = decode_ros_scan(
                index, sample.payload.to_bytes(), None if att is None else att.to_bytes()
            )
        except ScanError as exc:
            with self.cond:
                self.table.reject(index, exc.reason)
            return
        self._accept(scan)

    def _accept(self, scan: Scan) -> None:
        index = scan.sensor
        arrival_s = time.time()
        with self.cond:
            if self.stamps is not None:
                self.stamps.observe(index, stamp_s=scan.capture_time_s, arrival_s=arrival_s)
            if self.deadlines is not None:
                self.deadlines.arrival(index, capture_s=scan.capture_time_s, arrival_s=arrival_s)
                if self.trace is not None:
                    tick = self.deadlines.tick_of(scan.capture_time_s)
                    self.trace.arrival(index, tick=tick, arrival_s=arrival_s)
            self.table.offer(scan)
            epoch, newest = self.received.get(index, (scan.epoch, -1))
            newest = scan.seq if epoch != scan.epoch else max(newest, scan.seq)
            self.received[index] = (scan.epoch, newest)
            self.cond.notify_all()

    def on_clock(self, sample: Any) -> None:
        index = self._sensor(sample)
        if index is None:
            return
        try:
            mark = decode_clock(sample.payload.to_bytes())
        except ScanError:
            return
        with self.cond:
            self.clocks[index] = mark
            self.cond.notify_all()

    def tick_passed(self, index: int, tick: int) -> bool:
        """Lock-step: node ``index`` has marked ``tick`` and what it sent by then is here."""
        mark = self.clocks.get(index)
        if mark is None or mark[0] < tick:
            return False
        _, epoch, last_seq = mark
        if last_seq == NO_SEQ:
            return True
        got = self.received.get(index)
        return got is not None and got[0] == epoch and got[1] >= last_seq


class _Stats:
    def __init__(self, *, rule: str = "greedy", rule_source: str = "default") -> None:
        self.rule, self.rule_source = rule, rule_source
        self.ticks = 0
        self.missed_ticks = 0
        self.clock_timeouts = 0
        self.inference_s: list[float] = []
        self.present_ticks = np.zeros(len(SENSORS), dtype=np.int64)
        self.period_ticks = 0
        self.last: Fused | None = None

    def add(self, fused: Fused, inference_s: float) -> None:
        self.ticks += 1
        self.period_ticks += 1
        self.present_ticks += fused.present
        self.inference_s.append(inference_s)
        self.last = fused

    def record(self, inbox: _Inbox, kind: str) -> dict[str, Any]:
        inf = np.asarray(self.inference_s or [math.nan])
        rec: dict[str, Any] = {
            "policy/kind": kind,
            "policy/action_rule": self.rule,
            "policy/action_rule_source": self.rule_source,
            "policy/ticks": self.ticks,
            "policy/missed_ticks": self.missed_ticks,
            "policy/clock_timeouts": self.clock_timeouts,
            "policy/inference_s_p50": float(np.quantile(inf, 0.5)),
            "policy/inference_s_p99": float(np.quantile(inf, 0.99)),
            "policy/inference_s_max": float(inf.max()),
            "policy/unknown_keys": inbox.unknown_keys,
        }
        t = inbox.table
        for i, name in enumerate(SENSORS):
            age = None if self.last is None else float(self.last.ages_s[i])
            rec[f"policy/age_s[{name}]"] = age if age is not None and math.isfinite(age) else None
            rec[f"policy/present[{name}]"] = bool(self.last is not None and self.last.present[i])
            share = self.present_ticks[i] / self.period_ticks if self.period_ticks else None
            rec[f"policy/present_share[{name}]"] = None if share is None else float(share)
            rec[f"policy/accepted[{name}]"] = t.accepted[i]
            rec[f"policy/overtaken[{name}]"] = t.overtaken[i]
            rec[f"policy/restarts[{name}]"] = t.restarts[i]
        for key, n in sorted(t.rejected.items()):
            rec[f"policy/rejected[{key}]"] = n
        rec["policy/rejected"] = sum(t.rejected.values())
        if inbox.stamps is not None:
            rec.update(inbox.stamps.record())
        if inbox.deadlines is not None:
            d = inbox.deadlines
            for i, name in enumerate(SENSORS):
                rec[f"policy/deadline_ms[{name}]"] = 1000 * d.offset_s(i)
                rec[f"policy/link_loss[{name}]"] = d.loss(i)
                rec[f"policy/deadline_level[{name}]"] = d.level(i)
                rec[f"policy/late_scans[{name}]"] = d.late[i]
                rec[f"policy/silent[{name}]"] = d.silent(i, d.next_tick)
        self.inference_s.clear()
        self.present_ticks[:] = 0
        self.period_ticks = 0
        return rec


def run_policy_node(
    zenoh_cfg: ZenohConfig,
    config: RobotConfig,
    *,
    weights: str,
    ident: str = "policy",
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Decide every tick until stopped; returns the last stats record."""
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer, Members

    # ValueError names the file or the rule: before any session opens
    policy = load_policy(weights, config.action_rule)
    log.info("policy %s: %s", weights, policy.describe())
    # the plant reported an episode: the rule's memory and the previous action input go
    episode_ended = threading.Event()
    stop = stop or threading.Event()
    stop_on_signals(stop)
    keys = Keys(zenoh_cfg.run)
    trace_file = None
    if config.trace_path and not config.lockstep:
        trace_file = open(config.trace_path, "w")  # noqa: SIM115 (closed in the finally)
    inbox = _Inbox(
        config.max_age_s,
        stamps=None if config.lockstep else StampCheck(max_age_s=config.max_age_s),
        deadlines=None if config.lockstep else link_deadlines(config),
        trace=None
        if trace_file is None
        else TickTrace(
            trace_file,
            tick_s=config.tick_s,
            wait_s=config.wait_s,
            settings=deadline_settings(config),
        ),
    )
    stats = _Stats(rule=policy.rule, rule_source=policy.rule_source)
    record: dict[str, Any] = {}
    with open_session(zenoh_cfg) as session:
        action_pub = declare_publisher(session, keys.robot_action, lockstep=config.lockstep)
        subs = []
        ros = None
        if config.wire == "ros2":
            from fusionrl.robot.ros.nodes import RosCommands

            ros = RosCommands(
                session, config, epoch=secrets.randbits(64), on_scan=inbox.on_ros_scan
            )
        else:
            subs.append(session.declare_subscriber(keys.robot_scan_all, inbox.on_scan))
        alive = None
        if config.lockstep:
            subs.append(session.declare_subscriber(keys.robot_clock_all, inbox.on_clock))
            alive = Members.subscribe(session, keys)
        announcer = Announcer(session, keys, role="policy", ident=ident)

        # no-undo and a network that reads the previous action remember: the plant's episodes
        # clear it (greedy on a Table I network remembers nothing)
        if policy.rule != "greedy" or policy.takes_prev_action:
            subs.append(
                session.declare_subscriber(keys.robot_episode, lambda _sample: episode_ended.set())
            )

        def decide(tick: int, fused: Fused) -> None:
            if episode_ended.is_set():
                episode_ended.clear()
                policy.new_episode()
            t0 = time.perf_counter()
            action = policy(fused.scans, fused.present)
            inference_s = time.perf_counter() - t0
            capture = float(fused.capture_s[0]) if fused.present[0] else 0.0
            action_pub.put(
                encode_action(
                    ActionMessage(
                        action=action,
                        present=tuple(bool(p) for p in fused.present),  # type: ignore[arg-type]
                        tick=tick,
                        capture_time_s=capture,
                        decided_time_s=time.time(),
                        inference_s=inference_s,
                    )
                )
            )
            if ros is not None:
                ros.command(action)
            stats.add(fused, inference_s)

        try:
            if config.lockstep:
                assert alive is not None
                _lockstep_loop(config, inbox, alive, stats, decide, stop, announcer, policy)
            else:
                _realtime_loop(config, inbox, stats, decide, stop, announcer, policy)
        finally:
            with inbox.cond:
                record = stats.record(inbox, policy.kind)
            announcer.close()
            if alive is not None:
                alive.close()
            if ros is not None:
                ros.close()
            for sub in subs:
                sub.undeclare()
            action_pub.undeclare()
            if trace_file is not None:
                with inbox.cond:
                    assert inbox.trace is not None
                    inbox.trace.close()
                trace_file.close()
                log.info("tick trace: %d ticks in %s", inbox.trace.written, config.trace_path)
    log.info("policy stats at exit: %s", json.dumps(record))
    return record


def deadline_settings(config: RobotConfig) -> dict[str, Any]:
    """The settings of :class:`LinkDeadlines` other than the tick and the window's length."""
    return {
        "adaptive": config.deadline == "adaptive",
        "window": config.deadline_window,
        "quantile": config.deadline_quantile,
        "margin_s": config.deadline_margin_s,
        "floor_s": config.deadline_floor_s,
        "silent_ticks": config.deadline_silent_ticks,
        "worth": config.deadline_worth,
    }


def link_deadlines(config: RobotConfig) -> LinkDeadlines:
    """The real-time loop's per-lidar deadlines from the settings."""
    return LinkDeadlines(tick_s=config.tick_s, wait_s=config.wait_s, **deadline_settings(config))


def _publish_due(
    announcer: Any, config: RobotConfig, stats: _Stats, inbox: _Inbox, kind: str
) -> None:
    if announcer.due(config.stats_period_s):
        with inbox.cond:
            rec = stats.record(inbox, kind)
        announcer.publish(rec)


def _realtime_loop(
    config: RobotConfig,
    inbox: _Inbox,
    stats: _Stats,
    decide: Any,
    stop: threading.Event,
    announcer: Any,
    policy: RobotPolicy,
) -> None:
    tick_s = config.tick_s
    deadlines = inbox.deadlines
    assert deadlines is not None
    k = math.floor(time.time() / tick_s) + 1
    while not stop.is_set():
        open_s = k * tick_s
        if stop.wait(max(0.0, open_s - time.time())):
            break
        since = open_s - tick_s / 2  # a scan of this tick (captured on the grid point)
        with inbox.cond:
            # each lidar's deadline for this tick (at most wait_s after the opening, and moving
            # with the tick's first scan): wait while one still missing has not passed its own
            while not stop.is_set():
                until = deadlines.until_s(k)
                waiting = [u for i, u in enumerate(until) if not inbox.table.fresh(i, since)]
                left = max(waiting, default=0.0) - time.time()
                if not waiting or left <= 0:
                    break
                inbox.cond.wait(timeout=left)
            now = time.time()
            fused = inbox.table.fuse(now)
            deadlines.decided(k)
            if inbox.trace is not None:
                inbox.trace.decision(k, until_s=deadlines.until_s(k), decided_s=now)
        decide(k, fused)
        _publish_due(announcer, config, stats, inbox, policy.kind)
        k += 1
        late = math.floor((time.time() - config.wait_s) / tick_s) + 1  # first window still open
        if late > k:
            stats.missed_ticks += late - k
            k = late


def _lockstep_loop(
    config: RobotConfig,
    inbox: _Inbox,
    alive: Members,
    stats: _Stats,
    decide: Any,
    stop: threading.Event,
    announcer: Any,
    policy: RobotPolicy,
) -> None:
    decided = -1
    while not stop.is_set():
        with inbox.cond:
            ticks = [m[0] for m in inbox.clocks.values() if m[0] > decided]
            if not ticks:
                inbox.cond.wait(timeout=0.1)
                continue
            tick = min(ticks)

            def ready(tick: int = tick) -> bool:
                return stop.is_set() or all(
                    inbox.tick_passed(i, tick)
                    for i, name in enumerate(SENSORS)
                    if alive.has("sensor", name)
                )

            # in slices: a node's token leaving does not notify the condition
            guard = time.monotonic() + CLOCK_GUARD_S
            while not ready():
                if time.monotonic() > guard:
                    stats.clock_timeouts += 1
                    break
                inbox.cond.wait(timeout=0.02)
            if stop.is_set():
                break
            fused = inbox.table.fuse(tick * config.tick_s + config.wait_s)
        decide(tick, fused)
        decided = tick
        _publish_due(announcer, config, stats, inbox, policy.kind)
