"""Per-actor users, the operator and the robot side's users in the access rules
(fusionrl/app/security/grants.py)."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fusionrl.app.security import (
    ROBOT_USERS,
    ROLE_USERS,
    SecurityError,
    access_control,
    password_env,
    passwords_from_env,
    sensor_user,
    users_for,
)
from fusionrl.core.spec import SENSORS


def _grants(acl: dict, user: str) -> set[tuple[str, str, str]]:
    rules = {rule["id"]: rule for rule in acl["rules"]}
    subject = next(s["id"] for s in acl["subjects"] if s["usernames"] == [user])
    policy = next(p for p in acl["policies"] if p["subjects"] == [subject])
    return {
        (rules[r]["flows"][0], m, k)
        for r in policy["rules"]
        for m in rules[r]["messages"]
        for k in rules[r]["key_exprs"]
    }


def test_per_actor_users_replace_the_shared_one_and_name_their_own_keys() -> None:
    acl = access_control(run="r", actors=3)
    users = [s["usernames"][0] for s in acl["subjects"]]
    assert "actor" not in users
    assert users[-3:] == ["actor-0", "actor-1", "actor-2"]
    mine = _grants(acl, "actor-1")
    puts = {k for flow, m, k in mine if flow == "ingress" and m == "put"}
    assert puts == {"fusion/r/experience/actor-1", "fusion/r/stats/actor/actor-1"}
    assert ("ingress", "liveliness_token", "fusion/r/alive/actor/actor-1") in mine
    assert ("ingress", "declare_subscriber", "fusion/r/replay/ack/actor-1") in mine
    assert not any("actor-0" in k or "actor-2" in k for _, _, k in mine)
    # the shared user, by default, may put on any one experience/<id>
    assert ("ingress", "put", "fusion/r/experience/*") in _grants(access_control(run="r"), "actor")


def test_only_supervisor_and_operator_reach_control_actors() -> None:
    acl = access_control(run="r", actors=1)
    key = "fusion/r/control/actors"
    ask = [u for u in users_for(actors=1) if ("ingress", "query", key) in _grants(acl, u)]
    answer = [
        u for u in users_for(actors=1) if ("ingress", "declare_queryable", key) in _grants(acl, u)
    ]
    assert ask == ["supervisor", "operator"]
    assert answer == ["supervisor"]


def test_per_actor_passwords_are_required_and_named() -> None:
    env = {password_env(u): f"{u}-pw-0123456789" for u in users_for(actors=2)}
    assert password_env("actor-1") == "FUSIONRL_ACTOR_1_PASSWORD"
    assert passwords_from_env(env, actors=2)["actor-1"] == "actor-1-pw-0123456789"
    del env["FUSIONRL_ACTOR_1_PASSWORD"]
    with pytest.raises(SecurityError, match=r"FUSIONRL_ACTOR_1_PASSWORD$|ACTOR_1_PASSWORD \("):
        passwords_from_env(env, actors=2)
    for bad in (-1, 257):
        with pytest.raises(SecurityError, match="per-actor users need 0..256"):
            users_for(actors=bad)


def test_deploy_secrets_writes_one_password_per_actor(tmp_path: Path) -> None:
    from fusionrl.app.cli import app

    out = tmp_path / ".env"
    result = CliRunner().invoke(app, ["deploy", "secrets", "--env-file", str(out), "--actors", "3"])
    assert result.exit_code == 0, result.output
    names = [line.split("=")[0] for line in out.read_text().splitlines() if "=" in line]
    assert names == [password_env(u) for u in users_for(actors=3)]
    assert "FUSIONRL_ACTOR_PASSWORD" not in names and "FUSIONRL_ACTOR_2_PASSWORD" in names
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    result = CliRunner().invoke(
        app, ["deploy", "secrets", "--env-file", str(tmp_path / "x"), "--actors", "-2"]
    )
    assert result.exit_code == 2 and "--actors" in result.output


def test_an_actor_under_a_per_actor_user_must_use_that_id() -> None:
    """The router drops everything actor-1 puts under another id; say so at start instead."""
    from fusionrl.actors.actor import run_actor
    from fusionrl.core.config import load_settings

    settings = load_settings(None, {"zenoh": {"user": "actor-1", "password": "p" * 12}})
    with pytest.raises(ValueError, match="actor id 'actor-0' differs from its zenoh user"):
        run_actor(settings, actor_index=0, actor_id="actor-0")


def _puts(acl: dict, user: str) -> set[str]:
    """The keys ``user`` may put under ``fusion/``: our own wire (the ROS keys: _ros below)."""
    return {
        k
        for flow, m, k in _grants(acl, user)
        if flow == "ingress" and m == "put" and k.startswith("fusion/")
    }


def _ros(acl: dict, user: str) -> set[tuple[str, str, str]]:
    """``user``'s rules on the ROS 2 wire: keys outside ``fusion/``."""
    return {g for g in _grants(acl, user) if not g[2].startswith("fusion/")}


def test_each_sensor_user_names_only_its_own_lidar() -> None:
    acl = access_control(run="r", robot=True)
    assert [sensor_user(s) for s in SENSORS] == ["sensor-robot", "sensor-corner1", "sensor-corner2"]
    for sensor in SENSORS:
        mine = _grants(acl, sensor_user(sensor))
        assert _puts(acl, sensor_user(sensor)) == {
            f"fusion/r/robot/scan/{sensor}",
            f"fusion/r/robot/clock/{sensor}",
            f"fusion/r/stats/sensor/{sensor}",
        }
        assert ("ingress", "declare_subscriber", f"fusion/r/robot/frame/{sensor}") in mine
        assert ("ingress", "liveliness_token", f"fusion/r/alive/sensor/{sensor}") in mine
        mine = {g for g in mine if g[2].startswith("fusion/")}
        robot_keys = {k for _, _, k in mine if k.startswith("fusion/r/robot/")}
        assert robot_keys == {
            f"fusion/r/robot/{kind}/{sensor}" for kind in ("frame", "scan", "clock")
        }, sensor
        others = [s for s in SENSORS if s != sensor]
        assert not any(k.endswith(tuple(f"/{o}" for o in others)) for _, _, k in mine)
        assert not any("*" in k for _, _, k in mine if k != "fusion/r/**"), sensor  # discovery


def test_only_the_policy_puts_actions_and_only_the_plant_hears_them() -> None:
    acl = access_control(run="r", robot=True)
    users = users_for(robot=True)
    action = "fusion/r/robot/action"
    assert [u for u in users if action in _puts(acl, u)] == ["policy"]
    hear = [u for u in users if ("ingress", "declare_subscriber", action) in _grants(acl, u)]
    assert hear == ["plant"]
    scans = "fusion/r/robot/scan/*"
    assert [u for u in users if ("egress", "put", scans) in _grants(acl, u)] == ["policy"]
    assert _puts(acl, "plant") == {
        "fusion/r/robot/frame/*",
        "fusion/r/robot/episode",
        "fusion/r/stats/plant/*",
    }
    # no training user gains a robot key, no robot user reads training telemetry
    for user in ROLE_USERS:
        assert not any("/robot/" in k for _, _, k in _grants(acl, user)), user
    for user in ROBOT_USERS:
        assert not any("/stats/**" in k or "experience" in k for _, _, k in _grants(acl, user))


def test_robot_users_only_when_asked_for() -> None:
    default = [s["usernames"][0] for s in access_control()["subjects"]]
    assert default == list(ROLE_USERS) and users_for() == list(ROLE_USERS)
    assert users_for(actors=2, robot=True)[-5:] == list(ROBOT_USERS)
    env = {password_env(u): f"{u}-pw-0123456789" for u in users_for(robot=True)}
    assert passwords_from_env(env, robot=True)["sensor-corner1"] == "sensor-corner1-pw-0123456789"
    del env["FUSIONRL_SENSOR_CORNER2_PASSWORD"]
    assert "sensor-corner2" not in passwords_from_env(env)  # a training router needs none
    with pytest.raises(SecurityError, match="FUSIONRL_SENSOR_CORNER2_PASSWORD"):
        passwords_from_env(env, robot=True)
    with pytest.raises(SecurityError, match="sensor 'corner3'"):
        sensor_user("corner3")


def test_deploy_secrets_writes_the_robot_passwords(tmp_path: Path) -> None:
    from fusionrl.app.cli import app

    out = tmp_path / ".env"
    result = CliRunner().invoke(app, ["deploy", "secrets", "--env-file", str(out), "--robot"])
    assert result.exit_code == 0, result.output
    names = [line.split("=")[0] for line in out.read_text().splitlines() if "=" in line]
    assert names == [password_env(u) for u in users_for(robot=True)]
    assert names[-5:] == [
        "FUSIONRL_POLICY_PASSWORD",
        "FUSIONRL_PLANT_PASSWORD",
        "FUSIONRL_SENSOR_ROBOT_PASSWORD",
        "FUSIONRL_SENSOR_CORNER1_PASSWORD",
        "FUSIONRL_SENSOR_CORNER2_PASSWORD",
    ]


def test_the_launcher_logs_its_parts_in_as_the_robot_users() -> None:
    """`fusion robot --users`: fusionrl/robot/launch.py names its children as
    fusionrl/app/security/grants.py names the users (fusionrl/robot/ does not import fusionrl/app/),
    and reads the same password variables."""
    from fusionrl.robot.launch import PART_USERS, login_env, run_robot

    assert set(PART_USERS) == set(ROBOT_USERS)
    env = {password_env(u): f"{u}-pw-0123456789" for u in ROBOT_USERS}
    for user in ROBOT_USERS:
        got = login_env(user, env)
        assert got["FUSION_ZENOH__USER"] == user
        assert got["FUSION_ZENOH__PASSWORD"] == env[password_env(user)]
    with pytest.raises(ValueError, match="FUSIONRL_SENSOR_ROBOT_PASSWORD"):
        login_env("sensor-robot", {})
    with pytest.raises(ValueError, match="--users needs --connect"):
        run_robot(
            common=[], weights="w", plant_args=[], connect=None, log_dir=Path("x"), users=True
        )


def _included(granted: set[str], key: str) -> bool:
    import zenoh

    return any(zenoh.KeyExpr(g).includes(zenoh.KeyExpr(key)) for g in granted)


def _node_tokens(sensor_or_node: str, zid: str = "a1b2c3d4e5f60718") -> dict[str, list[str]]:
    """The tokens our ROS nodes declare (fusionrl/robot/ros/bus.py's layout), by node, in domain
    3."""
    from fusionrl.robot.ros.names import (
        CMD_VEL_QOS,
        LASER_SCAN,
        SENSOR_DATA_QOS,
        TWIST,
        UINT8,
        entity_token,
        node_token,
    )

    def ent(eid: int, kind: str, node: str, topic: str, t: object, qos: object) -> str:
        return entity_token(3, zid, 0, eid, kind=kind, node=node, topic=topic, msgtype=t, qos=qos)  # type: ignore[arg-type]

    tokens = {
        f"{s}_lidar": [
            node_token(3, zid, 0, name=f"{s}_lidar"),
            ent(1, "MP", f"{s}_lidar", f"/{s}/scan", LASER_SCAN, SENSOR_DATA_QOS),
        ]
        for s in SENSORS
    }
    tokens["policy"] = [
        node_token(3, zid, 0, name="policy"),
        ent(1, "MP", "policy", "/cmd_vel", TWIST, CMD_VEL_QOS),
        ent(2, "MP", "policy", "/robot/action", UINT8, CMD_VEL_QOS),
        *(
            ent(3 + i, "MS", "policy", f"/{s}/scan", LASER_SCAN, SENSOR_DATA_QOS)
            for i, s in enumerate(SENSORS)
        ),
    ]
    tokens["base"] = [
        node_token(3, zid, 0, name="base"),
        ent(1, "MS", "base", "/cmd_vel", TWIST, CMD_VEL_QOS),
        ent(2, "MS", "base", "/robot/action", UINT8, CMD_VEL_QOS),
    ]
    return tokens


def test_the_ros_wire_grants_each_robot_user_its_own_topics_and_tokens() -> None:
    from fusionrl.robot.ros.names import LASER_SCAN, TWIST, UINT8, topic_key
    from fusionrl.robot.ros.topics import scan_subscription_key

    acl = access_control(run="r", robot=True)
    tokens = _node_tokens("all")
    node_of = {
        **{sensor_user(s): f"{s}_lidar" for s in SENSORS},
        "policy": "policy",
        "plant": "base",
    }
    scan = {s: topic_key(3, f"/{s}/scan", LASER_SCAN) for s in SENSORS}
    cmd_vel, action = topic_key(3, "/cmd_vel", TWIST), topic_key(3, "/robot/action", UINT8)
    for user in ROBOT_USERS:
        ros = _ros(acl, user)
        puts = {k for f, m, k in ros if f == "ingress" and m == "put"}
        tok = {k for f, m, k in ros if m == "liveliness_token"}
        subs = {k for f, m, k in ros if f == "ingress" and m == "declare_subscriber"}
        # the tokens this user's node declares are granted, no other node's
        for node, keys in tokens.items():
            for key in keys:
                assert _included(tok, key) == (node == node_of[user]), (user, key)
        wanted = {
            "policy": {cmd_vel, action},
            "plant": set(),
            **{sensor_user(s): {scan[s]} for s in SENSORS},
        }[user]
        for key in [*scan.values(), cmd_vel, action]:
            assert _included(puts, key) == (key in wanted), (user, key)
        heard = {
            "policy": [scan_subscription_key(3)],
            "plant": [
                topic_key(3, "/cmd_vel", TWIST, type_hash="*"),
                topic_key(3, "/robot/action", UINT8, type_hash="*"),
            ],
        }.get(user, [])
        assert all(_included(subs, k) for k in heard) and (bool(subs) == bool(heard)), user
    # the training users gain no ROS key
    for user in ROLE_USERS:
        assert not _ros(acl, user), user
    with pytest.raises(SecurityError, match="no ROS 2 grants"):
        from fusionrl.app.security import ros_grants

        ros_grants("learner")
