"""The plant: the arena applying the policy's actions at 10 Hz (``fusion robot plant``).

On a real robot this is the base driver; here it is the simulator, and it owns the simulation:
it steps the arena, captures what each lidar sees and publishes it as that lidar's raw frame on
``robot/frame/<sensor>`` (the sensor nodes turn frames into scans, fusionrl.robot.sensor_node),
applies the action that arrives on ``robot/action``, and reports each episode on ``robot/episode``.

Episodes run from the same start configurations as ``fusion eval`` (``fusionrl/evaluation/data``, or
``--starts``), on the same vector backend with the arena's fault model off: the link models
are the only source of missing sensors.

**Real-time mode.** The plant keeps the shared wall clock's grid: at k x tick_s it applies the
action of tick k - 1 (if it arrived), captures and publishes the frames of tick k. A tick whose
action did not arrive in time leaves the robot where it stood (a base without a fresh command
stops; the arena has no stand-still action, so the step is not taken and not counted against
the 100-step limit) and is counted as missed; ``action_timeout_s`` without any action ends the
episode as stalled. The time from each scan's capture to its action's arrival here is the
latency budget (docs/robot.md).

**Lock-step mode.** The plant publishes the frames of tick t stamped with the virtual time
t x tick_s and waits for the action of tick t before stepping, without sleeping: the same
episodes as ``fusion eval`` whatever the machine's load, and as fast as the loop can go.

**Commands.** By default the action comes on ``robot/action`` (the policy node's message, which
also carries the decision's present mask and timings for the record). With ``plant_input =
"cmd_vel"`` (wire ros2) the plant is a ROS 2 base instead (node ``base``,
:class:`fusionrl.robot.ros.nodes.RosBase`): it moves by the Twist on ``/cmd_vel`` and grips when a
zero Twist comes with ``/robot/action`` = 6 (fusionrl/robot/ros/commands.py); in lock-step it takes
one command per tick in arrival order, in real time the newest that arrived during the tick. A
Twist tells no present mask and no timings, so the record then holds the latency from the
plant's own capture to the Twist's arrival, and no present share.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fusionrl.core.config import ArenaConfig, ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.spec import SENSORS
from fusionrl.robot.bus import declare_publisher, wait_matching
from fusionrl.robot.config import RobotConfig
from fusionrl.robot.quantiles import quantile_summary
from fusionrl.robot.scan import ActionMessage, Scan, ScanError, decode_action, encode_scan

if TYPE_CHECKING:
    from fusionrl.robot.ros.nodes import RosBase

__all__ = ["PlantError", "run_plant"]

log = logging.getLogger(__name__)

MEMBERS_WAIT_S = 60.0  # how long the plant waits for the policy node and the sensor nodes
GRIP_WAIT_S = 2.0  # lock-step, cmd_vel: how long a zero Twist waits for its /robot/action


class PlantError(RuntimeError):
    """The plant could not run its episodes (a node never came up)."""


@dataclass(frozen=True)
class _Command:
    """What the plant carries out for a tick: a motion, the grip, or None (stand still)."""

    action: int | None
    arrival_s: float
    meta: ActionMessage | None  # the policy's own message; None from /cmd_vel


class _Actions:
    """Actions by tick, from the subscriber callback on ``robot/action``."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.by_tick: dict[int, tuple[ActionMessage, float]] = {}
        self.rejected = 0

    def on_action(self, sample: Any) -> None:
        arrival = time.time()
        try:
            msg = decode_action(sample.payload.to_bytes())
        except ScanError:
            with self.cond:
                self.rejected += 1
            return
        with self.cond:
            self.by_tick[msg.tick] = (msg, arrival)
            self.cond.notify_all()

    def take(self, tick: int, timeout_s: float, since_s: float) -> _Command | None:
        with self.cond:
            self.cond.wait_for(lambda: tick in self.by_tick, timeout=max(0.0, timeout_s))
            got = self.by_tick.pop(tick, None)
            for old in [t for t in self.by_tick if t < tick]:
                del self.by_tick[old]
        return None if got is None else _Command(got[0].action, got[1], got[0])


class _Twists:
    """Commands from ``/cmd_vel`` and ``/robot/action``
    (:class:`fusionrl.robot.ros.nodes.RosBase`)."""

    def __init__(self, base: RosBase, *, lockstep: bool) -> None:
        self._base = base
        self._lockstep = lockstep

    @property
    def rejected(self) -> int:
        return sum(self._base.book.rejected.values())

    def take(self, tick: int, timeout_s: float, since_s: float) -> _Command | None:
        book, cond = self._base.book, self._base.cond
        with cond:
            if self._lockstep:  # one decision per tick, in order
                cond.wait_for(lambda: book.pending() > 0, timeout=max(0.0, timeout_s))
                if book.awaits_grip():
                    cond.wait_for(lambda: not book.awaits_grip(), timeout=GRIP_WAIT_S)
                got = book.take_next()
            else:  # the newest command that answered this tick
                got = book.take_newest(since_s)
        return None if got is None else _Command(got.action, got.arrival_s, None)


def run_plant(
    zenoh_cfg: ZenohConfig,
    arena: ArenaConfig,
    config: RobotConfig,
    *,
    configs: np.ndarray,
    require: tuple[str, ...] = SENSORS,
    out: Path | None = None,
    label: str = "",
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Run one episode per start configuration; returns (and writes to ``out``) the record."""
    from fusionrl.arena import SearchPickEnv
    from fusionrl.core.fileio import atomic_write_text
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer, Members
    from fusionrl.evaluation import EvalResult, configs_digest

    stop = stop or threading.Event()
    stop_on_signals(stop)
    keys = Keys(zenoh_cfg.run)
    cfg = arena.fault_free()
    env = SearchPickEnv(backend="vector", config=cfg)
    actions: Any = _Actions()
    episodes: list[dict[str, Any]] = []
    latency: list[float] = []
    inference: list[float] = []
    fused_s: list[float] = []
    back_s: list[float] = []
    t_start = time.monotonic()
    with open_session(zenoh_cfg) as session:
        frame_pubs = [
            declare_publisher(session, keys.robot_frame(s), lockstep=config.lockstep)
            for s in SENSORS
        ]
        episode_pub = session.declare_publisher(keys.robot_episode)
        epoch = int.from_bytes(np.random.default_rng().bytes(8), "little")
        base = None
        if config.plant_input == "cmd_vel":
            from fusionrl.robot.ros.nodes import RosBase

            base = RosBase(
                session, config, epoch=epoch, cond=threading.Condition(), clock=time.time
            )
            actions = _Twists(base, lockstep=config.lockstep)
            sub = None
        else:
            sub = session.declare_subscriber(keys.robot_action, actions.on_action)
        alive = Members.subscribe(session, keys)
        announcer = Announcer(session, keys, role="plant", ident="plant")

        def publish_frames(tick: int, capture_s: float, scans: np.ndarray) -> None:
            for i, pub in enumerate(frame_pubs):
                pub.put(encode_scan(Scan(i, tick, epoch, capture_s, scans[i])))

        try:
            members = [("policy", "policy"), *(("sensor", s) for s in require)]
            missing = alive.wait_for(members, MEMBERS_WAIT_S, stop)
            if missing:
                raise PlantError(f"not alive after {MEMBERS_WAIT_S:.0f} s: {missing}")
            for s in require:
                if not wait_matching(frame_pubs[SENSORS.index(s)], 10.0, stop):
                    raise PlantError(f"no subscriber on {keys.robot_frame(s)}")
            runner = _lockstep_episode if config.lockstep else _realtime_episode
            tick = 0 if config.lockstep else math.floor(time.time() / config.tick_s) + 1
            for i, row in enumerate(configs):
                if stop.is_set():
                    break
                obs, info = env.reset(options={"robot": row[:3], "can": row[3:]})
                ep, tick = runner(
                    env,
                    obs,
                    info,
                    config,
                    actions,
                    publish_frames,
                    tick,
                    stop,
                    (latency, inference, fused_s, back_s),
                )
                ep["episode"] = i
                episodes.append(ep)
                if ep["stalled"] and not alive.has("policy", "policy"):
                    raise PlantError(f"episode {i} stalled and the policy node is gone")
                episode_pub.put(json.dumps(ep))
                log.info(
                    "episode %d: return %.2f, success %s, final distance %.3f m, %d steps",
                    i,
                    ep["return"],
                    ep["success"],
                    ep["final_distance_m"],
                    ep["length"],
                )
                announcer.publish(
                    {
                        "plant/episodes": len(episodes),
                        "plant/last_return": ep["return"],
                        "plant/missed_actions": sum(e["missed_actions"] for e in episodes),
                        "plant/stalled_episodes": sum(e["stalled"] for e in episodes),
                        "plant/latency_s_p50": quantile_summary(latency)["p50"],
                        "plant/latency_s_p99": quantile_summary(latency)["p99"],
                    }
                )
        finally:
            env.close()
            announcer.close()
            alive.close()
            if sub is not None:
                sub.undeclare()
            if base is not None:
                base.close()
            episode_pub.undeclare()
            for pub in frame_pubs:
                pub.undeclare()
    n = len(episodes)
    result = EvalResult(
        returns=np.asarray([e["return"] for e in episodes], dtype=np.float64),
        successes=np.asarray([e["success"] for e in episodes], dtype=bool),
        final_distances=np.asarray([e["final_distance_m"] for e in episodes], dtype=np.float64),
        lengths=np.asarray([e["length"] for e in episodes], dtype=np.int64),
        sensors="robot-side",
        policy=label,
        meta={
            "episodes": n,
            "configs_sha256": configs_digest(configs[:n]) if n else None,
            "robot": {
                "mode": "lockstep" if config.lockstep else "realtime",
                "config": config.model_dump(),
                "wall_s": round(time.monotonic() - t_start, 2),
                "latency_s": quantile_summary(latency),
                "capture_to_fused_s": quantile_summary(fused_s),
                "decided_to_plant_s": quantile_summary(back_s),
                "inference_s": quantile_summary(inference),
                "missed_actions": sum(e["missed_actions"] for e in episodes),
                "stalled_episodes": sum(e["stalled"] for e in episodes),
                "plant_input": config.plant_input,
                "present_share": [
                    float(np.mean([e["present_share"][i] for e in episodes]))
                    if n and episodes[0]["present_share"] is not None
                    else None
                    for i in range(len(SENSORS))
                ],
                "rejected_actions": actions.rejected,
                "per_episode": episodes,
            },
        },
    )
    record = result.to_dict() if n else {"episodes": 0, **result.meta}
    if out is not None:
        atomic_write_text(out, json.dumps(record) + "\n", durable=False)
    return record


def _episode_record(
    reward_sum: float,
    info: dict[str, Any],
    steps: int,
    missed: int,
    stalled: bool,
    present: list[tuple[bool, bool, bool]] | None,
) -> dict[str, Any]:
    """``present`` None: the commands told no present mask (``/cmd_vel``)."""
    share = None
    if present is not None:
        mean = np.mean(np.asarray(present, dtype=float), axis=0) if present else np.zeros(3)
        share = [float(x) for x in mean]
    return {
        "return": float(reward_sum),
        "success": bool(info["success"]),
        "final_distance_m": float(info["distance"]),
        "length": steps,
        "missed_actions": missed,
        "stalled": stalled,
        "present_share": share,
    }


def _lockstep_episode(
    env: Any,
    obs: dict[str, Any],
    info: dict[str, Any],
    config: RobotConfig,
    actions: _Actions,
    publish_frames: Any,
    tick: int,
    stop: threading.Event,
    timings: tuple[list[float], ...],
) -> tuple[dict[str, Any], int]:
    inference = timings[1]
    ret, steps, missed, stalled = 0.0, 0, 0, False
    present: list[tuple[bool, bool, bool]] | None = None if config.plant_input == "cmd_vel" else []
    while not stop.is_set():
        publish_frames(tick, tick * config.tick_s, obs["scans"])
        got = actions.take(tick, config.action_timeout_s, tick * config.tick_s)
        tick += 1
        if got is None:
            stalled = True
            log.warning(
                "no action for tick %d within %.1f s: episode stalled",
                tick - 1,
                config.action_timeout_s,
            )
            break
        if got.meta is not None and present is not None:
            inference.append(got.meta.inference_s)
            present.append(got.meta.present)
        if got.action is None:  # a zero Twist that is no grip: the base stands
            missed += 1
            continue
        obs, reward, terminated, truncated, info = env.step(got.action)
        ret += float(reward)
        steps += 1
        if terminated or truncated:
            break
    return _episode_record(ret, info, steps, missed, stalled, present), tick


def first_grid_tick(tick: int, now_s: float, tick_s: float) -> int:
    """The tick an episode's first capture is on: ``tick``, or the next grid point after
    ``now_s`` if that one has passed (the reset took longer than the rest of the tick). A
    capture made at once instead would be off the grid, and the next one, on the grid point
    after it, would belong to the same tick of the policy node's: two scans of one tick."""
    return max(tick, math.floor(now_s / tick_s) + 1)


def _realtime_episode(
    env: Any,
    obs: dict[str, Any],
    info: dict[str, Any],
    config: RobotConfig,
    actions: _Actions,
    publish_frames: Any,
    tick: int,
    stop: threading.Event,
    timings: tuple[list[float], ...],
) -> tuple[dict[str, Any], int]:
    latency, inference, fused_s, back_s = timings
    tick_s = config.tick_s
    tick = first_grid_tick(tick, time.time(), tick_s)
    ret, steps, missed, stalled = 0.0, 0, 0, False
    present: list[tuple[bool, bool, bool]] | None = None if config.plant_input == "cmd_vel" else []
    if stop.wait(max(0.0, tick * tick_s - time.time())):
        return _episode_record(ret, info, steps, missed, stalled, present), tick
    capture_s = time.time()
    publish_frames(tick, capture_s, obs["scans"])
    last_action_s = time.monotonic()
    while not stop.is_set():
        # the next grid point: apply what answered this tick, then capture the next
        if stop.wait(max(0.0, (tick + 1) * tick_s - time.time())):
            break
        got = actions.take(tick, 0.0, capture_s)
        tick += 1
        if got is None or got.action is None:  # none came, or a zero Twist that is no grip
            missed += 1
            if time.monotonic() - last_action_s > config.action_timeout_s:
                stalled = True
                break
            capture_s = time.time()
            publish_frames(tick, capture_s, obs["scans"])  # the lidars keep scanning
            continue
        last_action_s = time.monotonic()
        msg = got.meta
        if msg is None:  # /cmd_vel: from this tick's capture to the command's arrival
            latency.append(got.arrival_s - capture_s)
        elif msg.capture_time_s > 0:
            latency.append(got.arrival_s - msg.capture_time_s)
            # the budget's parts: scans reach the policy and are fused, then inference, then
            # the action's way back (decided_time_s is taken right after inference)
            fused_s.append(msg.decided_time_s - msg.inference_s - msg.capture_time_s)
            back_s.append(got.arrival_s - msg.decided_time_s)
        if msg is not None and present is not None:
            inference.append(msg.inference_s)
            present.append(msg.present)
        obs, reward, terminated, truncated, info = env.step(got.action)
        ret += float(reward)
        steps += 1
        if terminated or truncated:
            break
        capture_s = time.time()
        publish_frames(tick, capture_s, obs["scans"])
    return _episode_record(ret, info, steps, missed, stalled, present), tick
