"""The plant: the arena applying the policy's actions at 10 Hz (``fusion robot plant``).

On a real robot this is the base driver; here it is the simulator, and it owns the simulation:
it steps the arena, captures what each lidar sees and publishes it as that lidar's raw frame on
``robot/frame/<sensor>`` (the sensor nodes turn frames into scans, robot.sensor_node), applies
the action that arrives on ``robot/action``, and reports each episode on ``robot/episode``.

Episodes run from the same start configurations as ``fusion eval`` (``actors/data``, or
``--configs``), on the same vector backend with the arena's fault model off: the link models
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
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from fusion.config import ArenaConfig, ZenohConfig
from fusion.keys import Keys
from fusion.lifecycle import stop_on_signals
from fusion.spec import SENSORS
from robot.bus import declare_publisher, wait_matching
from robot.config import RobotConfig
from robot.scan import ActionMessage, Scan, ScanError, decode_action, encode_scan

__all__ = ["PlantError", "run_plant"]

log = logging.getLogger(__name__)

MEMBERS_WAIT_S = 60.0  # how long the plant waits for the policy node and the sensor nodes


class PlantError(RuntimeError):
    """The plant could not run its episodes (a node never came up)."""


class _Actions:
    """Actions by tick, from the subscriber callback."""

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

    def take(self, tick: int, timeout_s: float) -> tuple[ActionMessage, float] | None:
        with self.cond:
            self.cond.wait_for(lambda: tick in self.by_tick, timeout=max(0.0, timeout_s))
            got = self.by_tick.pop(tick, None)
            for old in [t for t in self.by_tick if t < tick]:
                del self.by_tick[old]
            return got


def _quantiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    v = np.asarray(values)
    return {
        "p50": float(np.quantile(v, 0.5)),
        "p99": float(np.quantile(v, 0.99)),
        "max": float(v.max()),
        "n": int(v.size),
    }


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
    from actors.arena import SearchPickEnv
    from actors.evaluation import EvalResult, configs_digest
    from fusion.fileio import atomic_write_text
    from fusion.session import open_session
    from fusion.stats import Announcer, Members

    stop = stop or threading.Event()
    stop_on_signals(stop)
    keys = Keys(zenoh_cfg.run)
    cfg = arena.model_copy(update={
        "backend": "vector", "sensor_offline_episode_p": 0.0, "sensor_offline_step_p": 0.0,
        "ray_dropout_p": 0.0,
    })  # fmt: skip
    env = SearchPickEnv(backend="vector", config=cfg)
    actions = _Actions()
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
        sub = session.declare_subscriber(keys.robot_action, actions.on_action)
        alive = Members.subscribe(session, keys)
        announcer = Announcer(session, keys, role="plant", ident="plant")
        epoch = int.from_bytes(np.random.default_rng().bytes(8), "little")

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
                    env, obs, info, config, actions, publish_frames, tick, stop,
                    (latency, inference, fused_s, back_s),
                )  # fmt: skip
                ep["episode"] = i
                episodes.append(ep)
                if ep["stalled"] and not alive.has("policy", "policy"):
                    raise PlantError(f"episode {i} stalled and the policy node is gone")
                episode_pub.put(json.dumps(ep))
                log.info(
                    "episode %d: return %.2f, success %s, final distance %.3f m, %d steps",
                    i, ep["return"], ep["success"], ep["final_distance_m"], ep["length"],
                )  # fmt: skip
                announcer.publish({
                    "plant/episodes": len(episodes),
                    "plant/last_return": ep["return"],
                    "plant/missed_actions": sum(e["missed_actions"] for e in episodes),
                    "plant/stalled_episodes": sum(e["stalled"] for e in episodes),
                    "plant/latency_s_p50": _quantiles(latency)["p50"],
                    "plant/latency_s_p99": _quantiles(latency)["p99"],
                })  # fmt: skip
        finally:
            env.close()
            announcer.close()
            alive.close()
            sub.undeclare()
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
                "latency_s": _quantiles(latency),
                "capture_to_fused_s": _quantiles(fused_s),
                "decided_to_plant_s": _quantiles(back_s),
                "inference_s": _quantiles(inference),
                "missed_actions": sum(e["missed_actions"] for e in episodes),
                "stalled_episodes": sum(e["stalled"] for e in episodes),
                "present_share": [
                    float(np.mean([e["present_share"][i] for e in episodes])) if n else None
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
    reward_sum: float, info: dict[str, Any], steps: int, missed: int, stalled: bool,
    present: list[tuple[bool, bool, bool]],
) -> dict[str, Any]:  # fmt: skip
    share = np.mean(np.asarray(present, dtype=float), axis=0) if present else np.zeros(3)
    return {
        "return": float(reward_sum),
        "success": bool(info["success"]),
        "final_distance_m": float(info["distance"]),
        "length": steps,
        "missed_actions": missed,
        "stalled": stalled,
        "present_share": [float(x) for x in share],
    }


def _lockstep_episode(
    env: Any, obs: dict[str, Any], info: dict[str, Any], config: RobotConfig, actions: _Actions,
    publish_frames: Any, tick: int, stop: threading.Event, timings: tuple[list[float], ...],
) -> tuple[dict[str, Any], int]:  # fmt: skip
    inference = timings[1]
    ret, steps, stalled = 0.0, 0, False
    present: list[tuple[bool, bool, bool]] = []
    while not stop.is_set():
        publish_frames(tick, tick * config.tick_s, obs["scans"])
        got = actions.take(tick, config.action_timeout_s)
        tick += 1
        if got is None:
            stalled = True
            log.warning("no action for tick %d within %.1f s: episode stalled", tick - 1,
                        config.action_timeout_s)  # fmt: skip
            break
        msg, _ = got
        inference.append(msg.inference_s)
        present.append(msg.present)
        obs, reward, terminated, truncated, info = env.step(msg.action)
        ret += float(reward)
        steps += 1
        if terminated or truncated:
            break
    return _episode_record(ret, info, steps, 0, stalled, present), tick


def _realtime_episode(
    env: Any, obs: dict[str, Any], info: dict[str, Any], config: RobotConfig, actions: _Actions,
    publish_frames: Any, tick: int, stop: threading.Event, timings: tuple[list[float], ...],
) -> tuple[dict[str, Any], int]:  # fmt: skip
    latency, inference, fused_s, back_s = timings
    tick_s = config.tick_s
    ret, steps, missed, stalled = 0.0, 0, 0, False
    present: list[tuple[bool, bool, bool]] = []
    if stop.wait(max(0.0, tick * tick_s - time.time())):
        return _episode_record(ret, info, steps, missed, stalled, present), tick
    publish_frames(tick, time.time(), obs["scans"])
    last_action_s = time.monotonic()
    while not stop.is_set():
        # the next grid point: apply what answered this tick, then capture the next
        if stop.wait(max(0.0, (tick + 1) * tick_s - time.time())):
            break
        got = actions.take(tick, 0.0)
        tick += 1
        if got is None:
            missed += 1
            if time.monotonic() - last_action_s > config.action_timeout_s:
                stalled = True
                break
            publish_frames(tick, time.time(), obs["scans"])  # the lidars keep scanning
            continue
        msg, arrival = got
        last_action_s = time.monotonic()
        if msg.capture_time_s > 0:
            latency.append(arrival - msg.capture_time_s)
            # the budget's parts: scans reach the policy and are fused, then inference, then
            # the action's way back (decided_time_s is taken right after inference)
            fused_s.append(msg.decided_time_s - msg.inference_s - msg.capture_time_s)
            back_s.append(arrival - msg.decided_time_s)
        inference.append(msg.inference_s)
        present.append(msg.present)
        obs, reward, terminated, truncated, info = env.step(msg.action)
        ret += float(reward)
        steps += 1
        if terminated or truncated:
            break
        publish_frames(tick, time.time(), obs["scans"])
    return _episode_record(ret, info, steps, missed, stalled, present), tick
