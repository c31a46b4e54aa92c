"""The robot side under the secured router (fusionrl/app/security/grants.py, ``robot=True``;
docs/robot.md).

One ``fusion deploy router --robot`` for the module, on a free loopback port (plain TCP: the
access rules are the same with TLS, tests/integration/test_security.py covers TLS):

- a sensor node's credential puts only its own lidar's keys: ``sensor-corner1``'s scan on
  corner2's key and its action never arrive, its own scan does; the policy's action does;
- on the ROS 2 wire the same: ``sensor-corner1``'s LaserScan on ``/corner2/scan`` and its Twist
  on ``/cmd_vel`` never arrive, its own ``/corner1/scan`` and the policy's ``/cmd_vel`` do;
- the real robot side, each part its own user (three sensor nodes, the policy node, the plant,
  lock-step), runs a whole episode on either wire (on ``ros2`` the plant driving from
  ``/cmd_vel``): the grants allow everything the code really does (frames, scans, clock marks,
  actions, commands, stats, liveliness, the ROS nodes' tokens and the publishers' matching).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from conftest import (
    child_env,
    fusion_argv,
    secured_router,
    wait_for,
)

from fusionrl.app.security import password_env, sensor_user, users_for
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.spec import SENSORS

pytestmark = pytest.mark.integration

KEYS = Keys("robotsec")
PASSWORDS = {user: f"{user}-pw-0123456789" for user in users_for(robot=True)}


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    with secured_router(PASSWORDS, "--robot") as ep:
        yield ep


def _cfg(endpoint: str, user: str) -> ZenohConfig:
    return ZenohConfig(
        run=KEYS.run, connect=(endpoint,), user=user, password=PASSWORDS[user], open_timeout_s=3.0
    )


def _as(endpoint: str, user: str) -> contextlib.AbstractContextManager[zenoh.Session]:
    return open_session(_cfg(endpoint, user))


def test_a_sensor_user_puts_only_its_own_lidar_and_no_action(endpoint: str) -> None:
    scans: list[tuple[str, bytes]] = []
    actions: list[bytes] = []
    block = zenoh.CongestionControl.BLOCK
    with (
        _as(endpoint, "policy") as policy,
        _as(endpoint, "plant") as plant,
        _as(endpoint, sensor_user("corner1")) as corner1,
    ):
        subs = [
            policy.declare_subscriber(
                KEYS.robot_scan_all,
                lambda s: scans.append((str(s.key_expr), s.payload.to_bytes())),
            ),
            plant.declare_subscriber(
                KEYS.robot_action, lambda s: actions.append(s.payload.to_bytes())
            ),
        ]
        try:
            time.sleep(0.3)  # declarations reach the router
            corner1.put(KEYS.robot_scan("corner2"), b"forged", congestion_control=block)
            corner1.put(KEYS.robot_action, b"forged", congestion_control=block)
            # the controls, sent after the forgeries on the same sessions
            corner1.put(KEYS.robot_scan("corner1"), b"own", congestion_control=block)
            policy.put(KEYS.robot_action, b"decided", congestion_control=block)
            wait_for(lambda: scans and actions, 5.0, "corner1's own scan and the policy's action")
            time.sleep(0.3)  # anything forged would have arrived by now
            assert scans == [(KEYS.robot_scan("corner1"), b"own")]
            assert actions == [b"decided"]
        finally:
            for sub in subs:
                sub.undeclare()


def test_a_sensor_user_puts_only_its_own_ros_topic_and_no_command(endpoint: str) -> None:
    from fusionrl.robot.ros.names import LASER_SCAN, TWIST, topic_key
    from fusionrl.robot.ros.topics import scan_subscription_key

    scans: list[tuple[str, bytes]] = []
    commands: list[bytes] = []
    block = zenoh.CongestionControl.BLOCK
    cmd_vel = topic_key(4, "/cmd_vel", TWIST)
    with (
        _as(endpoint, "policy") as policy,
        _as(endpoint, "plant") as plant,
        _as(endpoint, sensor_user("corner1")) as corner1,
    ):
        subs = [
            policy.declare_subscriber(
                scan_subscription_key(4),
                lambda s: scans.append((str(s.key_expr), s.payload.to_bytes())),
            ),
            plant.declare_subscriber(
                topic_key(4, "/cmd_vel", TWIST, type_hash="*"),
                lambda s: commands.append(s.payload.to_bytes()),
            ),
        ]
        try:
            time.sleep(0.3)  # declarations reach the router
            corner1.put(
                topic_key(4, "/corner2/scan", LASER_SCAN), b"forged", congestion_control=block
            )
            corner1.put(
                topic_key(4, "/robot/scan", LASER_SCAN), b"forged", congestion_control=block
            )
            corner1.put(cmd_vel, b"forged", congestion_control=block)
            own = topic_key(4, "/corner1/scan", LASER_SCAN)
            corner1.put(own, b"own", congestion_control=block)
            policy.put(cmd_vel, b"decided", congestion_control=block)
            wait_for(lambda: scans and commands, 5.0, "corner1's own scan and the policy's Twist")
            time.sleep(0.3)  # anything forged would have arrived by now
            assert scans == [(own, b"own")]
            assert commands == [b"decided"]
        finally:
            for sub in subs:
                sub.undeclare()


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained acc-dp network of the test's own (tests/integration/test_robot.py)."""
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save

    path = tmp_path_factory.mktemp("robotsec") / "acc-dp.safetensors"
    return save(
        path, make_q_network("acc-dp", seed=3), architecture="acc-dp", version=1, learner_step=0
    )


@pytest.mark.parametrize("wire", ["fusion", "ros2"])
def test_the_robot_side_runs_an_episode_each_part_under_its_own_user(
    endpoint: str, weights: Path, wire: str
) -> None:
    """The real nodes and plant (in threads, to save the processes' start-up), lock-step: an
    episode ends with every sensor present on every tick and no stall; on the ROS wire the
    scans are LaserScans and the plant takes its commands from /cmd_vel, so the episode is
    the one ``fusion eval`` gives on the same start."""
    from fusionrl.core.config import ArenaConfig
    from fusionrl.evaluation import load_configs
    from fusionrl.robot.config import RobotConfig
    from fusionrl.robot.plant import run_plant
    from fusionrl.robot.policy_node import run_policy_node
    from fusionrl.robot.sensor_node import run_sensor_node

    ros = {"wire": "ros2", "plant_input": "cmd_vel"} if wire == "ros2" else {}
    config = RobotConfig(lockstep=True, action_timeout_s=5.0, **ros)
    stop = threading.Event()  # the nodes'; the plant ends by itself after its episode
    errors: list[BaseException] = []
    records: list[dict[str, Any]] = []

    def part(target: Any, *args: Any, **kwargs: Any) -> threading.Thread:
        def body() -> None:
            try:
                out = target(*args, **kwargs)
            except BaseException as exc:  # reported by the test, not lost in the thread
                errors.append(exc)
            else:
                if target is run_plant:
                    records.append(out)

        thread = threading.Thread(target=body, daemon=True)  # a thread: no signal handlers
        thread.start()
        return thread

    nodes = [
        part(run_sensor_node, _cfg(endpoint, sensor_user(s)), config, sensor=s, stop=stop)
        for s in SENSORS
    ]
    nodes.append(
        part(run_policy_node, _cfg(endpoint, "policy"), config, weights=str(weights), stop=stop)
    )
    plant = part(
        run_plant,
        _cfg(endpoint, "plant"),
        ArenaConfig(max_episode_steps=8),
        config,
        configs=load_configs()[:1],
        stop=threading.Event(),
    )
    try:
        plant.join(timeout=60)
    finally:
        stop.set()
        for thread in nodes:
            thread.join(timeout=10)
    assert not errors, errors
    assert records, "the plant did not finish its episode within 60 s"
    record = records[0]
    assert record["episodes"] == 1, record
    rb = record["robot"]
    assert rb["stalled_episodes"] == 0 and rb["rejected_actions"] == 0
    assert rb["per_episode"][0]["length"] >= 1
    if wire == "fusion":
        assert rb["present_share"] == [1.0, 1.0, 1.0]
        return
    # from /cmd_vel: no present mask, but the episode of fusion eval with every sensor present
    from fusionrl.evaluation import evaluate

    assert rb["plant_input"] == "cmd_vel" and rb["present_share"] == [None, None, None]
    ref = evaluate(
        weights, configs=load_configs()[:1], sensors="all", arena=ArenaConfig(max_episode_steps=8)
    )
    assert record["returns"] == pytest.approx(ref.returns.tolist(), abs=1e-9)
    assert record["lengths"] == ref.lengths.tolist()
    assert record["successes"] == ref.successes.tolist()
    assert rb["missed_actions"] == 0


def test_fusion_robot_users_logs_each_part_in_as_its_own_user(
    endpoint: str, weights: Path, tmp_path: Path
) -> None:
    """``fusion robot --users --connect``: the launcher's processes, each under its own user and
    password from FUSIONRL_<USER>_PASSWORD, run an episode through the secured router."""
    out = tmp_path / "record.json"
    env = {k: v for k, v in child_env().items() if not k.startswith("FUSIONRL_")}
    env.update({password_env(user): pw for user, pw in PASSWORDS.items()})
    env["FUSION_ARENA__MAX_EPISODE_STEPS"] = "8"
    done = subprocess.run(
        fusion_argv(
            "robot",
            "--weights",
            str(weights),
            "--lockstep",
            "--episodes",
            "1",
            "--users",
            "--connect",
            endpoint,
            "--run",
            "robotsec-cli",
            "--out",
            str(out),
            "--log-dir",
            str(tmp_path / "logs"),
            "--timeout-s",
            "60",
        ),
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    logs = {p.name: p.read_text()[-1500:] for p in (tmp_path / "logs").glob("*.log")}
    assert done.returncode == 0, (done.stderr, logs)
    record = json.loads(out.read_text())
    assert record["episodes"] == 1 and record["robot"]["stalled_episodes"] == 0
    assert record["robot"]["present_share"] == [1.0, 1.0, 1.0]
    # without the passwords the launcher refuses before it starts anything
    del env[password_env("sensor-corner2")]
    refused = subprocess.run(
        fusion_argv("robot", "--weights", str(weights), "--users", "--connect", endpoint),
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert refused.returncode == 2 and "FUSIONRL_SENSOR_CORNER2_PASSWORD" in refused.stderr
