"""Who may do what on the secured router: one table, :data:`ROLE_GRANTS`, and per-actor and
robot users, turned into zenoh's ``access_control`` section by :func:`access_control` (rules,
subjects by user name, policies, default deny).

Actors have two ways to log in. By default every actor shares the ``actor`` user, which may put
on any ``experience/<id>``: fine for replicas of one compose service, but one actor can then
speak for another. With ``actors=N`` (``fusion deploy router --actors N``, ``fusion deploy
secrets --actors N``) each actor ``actor-<i>`` is a user of its own whose rules name its own
keys only: ``experience/actor-<i>``, ``stats/actor/actor-<i>``, ``alive/actor/actor-<i>`` and
``replay/ack/actor-<i>``; the shared ``actor`` user is then not accepted at all. The replay
refuses a message whose header names another sender than its key (``sender_mismatch``), so
under per-actor users the sender id of every stored transition is the authenticated one.

The robot side (fusionrl/robot/, docs/robot.md) logs in with ``robot=True`` (``fusion deploy router
--robot``, ``fusion deploy secrets --robot``): the users ``policy`` and ``plant`` and one user
per sensor node, ``sensor-robot``, ``sensor-corner1`` and ``sensor-corner2``
(:func:`sensor_user`), each allowed what its process does and nothing more. A sensor node hears
its own lidar's frames (``robot/frame/<s>``) and puts its own scans and lock-step clock marks
(``robot/scan/<s>``, ``robot/clock/<s>``) and its own stats and token
(``stats/sensor/<s>``, ``alive/sensor/<s>``); no sensor credential can speak for another lidar
or put an action. The policy node hears every scan and clock mark and puts ``robot/action``;
the plant puts every frame and ``robot/episode`` and hears ``robot/action``; both watch who is
alive (``fusionrl.core.stats.Members``). Robot users read no training telemetry, and no training
user gains a robot key.

The same users hold the ROS 2 wire (``--wire ros2``, fusionrl/robot/ros/; docs/robot.md), whose keys
lie outside ``fusion/<run>/`` (:func:`ros_grants`, any ROS domain): a sensor node puts only its own
``<domain>/<sensor>/scan/<LaserScan>/<hash>`` and declares only its own ROS node's tokens
(``@ros2_lv/<domain>/<zid>/.../NN/%/%/<sensor>_lidar`` and the ``MP`` token of its scan topic);
the policy node hears every LaserScan, puts ``/cmd_vel`` and ``/robot/action`` and declares its
node's tokens; the plant, taking its commands from ``/cmd_vel`` (``robot.plant_input``), hears
those two topics and declares the tokens of its node ``base``. Each may learn which
subscribers of the topics it publishes exist. No sensor credential can put another lidar's
LaserScan, a command, or a token in another node's name.

``control/actors`` (``fusion scale actors N``) is answered only by the ``supervisor`` user and
asked only by the ``supervisor`` and ``operator`` users: no actor, learner, replay or monitor
credential can change the number of actors.

How zenoh's access control decides (zenoh 1.x manual, "Access Control"): a router checks a
message when it comes in (``ingress``, against the sender's subject) and when it goes out
(``egress``, against the receiver's subject). So a put from an actor to the replay needs the
actor's ingress ``put`` and the replay's egress ``put``; a query needs the asker's ingress
``query`` and the answerer's egress ``query``, and the reply the answerer's ingress ``reply``
and the asker's egress ``reply``. A rule matches only keys *included* in its key expression:
a subscriber on ``fusion/<run>/**`` is denied even where ``fusion/<run>/stats/**`` is allowed.
Denied traffic is dropped silently (docs/architecture.md, "Security").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from fusionrl.app.security.errors import SecurityError
from fusionrl.core.spec import SENSORS

__all__ = [
    "MAX_ACTOR_USERS",
    "ROBOT_USERS",
    "ROLE_GRANTS",
    "ROLE_USERS",
    "SHARED_ACTOR",
    "Grant",
    "access_control",
    "actor_grants",
    "actor_user",
    "ros_grants",
    "sensor_grants",
    "sensor_user",
    "users_for",
]

Flow = Literal["ingress", "egress"]

# One zenoh user per role; by default every actor of a cluster shares the "actor" user (per-actor
# users instead: actors=N below). "operator" is the person who runs `fusion scale`.
ROLE_USERS = ("actor", "learner", "replay", "monitor", "supervisor", "operator")
SHARED_ACTOR = "actor"
# The most per-actor users a router config holds (cluster.actors' own bound).
MAX_ACTOR_USERS = 256
# The robot side's users (robot=True below): its policy node, its plant, one per sensor node.
ROBOT_USERS = ("policy", "plant", *(f"sensor-{s}" for s in SENSORS))


@dataclass(frozen=True)
class Grant:
    """Allow ``messages`` on ``keys`` in one ``flow``: keys relative to ``fusion/<run>/``, or
    whole key expressions with ``rooted`` (the ROS 2 wire's, which live outside it)."""

    flow: Flow
    messages: tuple[str, ...]
    keys: tuple[str, ...]
    rooted: bool = False


def _sender(*keys: str, rooted: bool = False) -> list[Grant]:
    return [Grant("ingress", ("put",), keys, rooted)]


def _receiver(*keys: str, rooted: bool = False) -> list[Grant]:
    return [
        Grant("ingress", ("declare_subscriber",), keys, rooted),
        Grant("egress", ("put",), keys, rooted),
    ]


def _asker(*keys: str) -> list[Grant]:
    return [Grant("ingress", ("query",), keys), Grant("egress", ("reply",), keys)]


def _answerer(*keys: str) -> list[Grant]:
    return [
        Grant("ingress", ("declare_queryable",), keys),
        Grant("egress", ("query",), keys),
        Grant("ingress", ("reply",), keys),
    ]


def _announcer(role: str) -> list[Grant]:
    """Its own stats records and liveliness token (fusionrl.core.stats.Announcer)."""
    return [
        *_sender(f"stats/{role}/*"),
        Grant("ingress", ("liveliness_token",), (f"alive/{role}/*",)),
    ]


# Every role learns which subscribers and queryables exist under fusion/<run>/ (key names
# only, no data). Without it zenoh's write-side filtering keeps a declared publisher silent:
# it never hears of a matching subscriber (measured here with fusionrl.core.stats.Announcer). The
# key is the broad one because a declaration is matched whole: the monitor's ``stats/**`` is not
# included in ``stats/actor/*``.
_DISCOVERY = [Grant("egress", ("declare_subscriber", "declare_queryable"), ("**",))]

# Who is alive: a liveliness subscriber with history or a liveliness get on alive/**
# (fusionrl.core.stats.Members, the healthchecks).
_LIVELINESS_READER = [
    Grant("ingress", ("declare_liveliness_subscriber", "liveliness_query"), ("alive/**",)),
    Grant("egress", ("liveliness_token", "reply"), ("alive/**",)),
]

# Telemetry is readable by every role: the supervisor and the healthchecks watch liveliness,
# the monitor reads everything here and nothing else.
_TELEMETRY_READER = [*_DISCOVERY, *_receiver("stats/**"), *_LIVELINESS_READER]


def actor_grants(ident: str = "*") -> list[Grant]:
    """An actor's rules: put ``experience/<ident>``, receive weights and its acks, ask
    ``weights/latest`` and ``replay/info``, announce itself as ``actor/<ident>``.

    ``"*"``: the shared ``actor`` user, any id (one key segment); an id: that actor only.
    """
    return [
        *_sender(f"experience/{ident}"),
        *_receiver("weights", f"replay/ack/{ident}"),
        *_asker("weights/latest", "replay/info"),
        *_sender(f"stats/actor/{ident}"),
        Grant("ingress", ("liveliness_token",), (f"alive/actor/{ident}",)),
        *_TELEMETRY_READER,
    ]


def actor_user(index: int) -> str:
    """The user name, and the actor id, of per-actor credentials: ``actor-<index>``."""
    return f"actor-{index}"


def sensor_user(sensor: str) -> str:
    """The zenoh user of one sensor node (fusionrl/robot/sensor_node.py): ``sensor-<sensor>``."""
    if sensor not in SENSORS:
        raise SecurityError(f"sensor {sensor!r}: choose one of {', '.join(SENSORS)}")
    return f"sensor-{sensor}"


def sensor_grants(sensor: str) -> list[Grant]:
    """A sensor node's rules: hear its own lidar's frames from the plant, put its own scans and
    (lock-step) clock marks, announce itself as ``sensor/<sensor>``. Nothing of another lidar,
    no action, no telemetry of others."""
    sensor_user(sensor)  # refuses an unknown sensor
    return [
        *_receiver(f"robot/frame/{sensor}"),
        *_sender(f"robot/scan/{sensor}", f"robot/clock/{sensor}"),
        *_sender(f"stats/sensor/{sensor}"),
        Grant("ingress", ("liveliness_token",), (f"alive/sensor/{sensor}",)),
        *_DISCOVERY,
    ]


def ros_grants(user: str) -> list[Grant]:
    """What ``user`` (a robot user) does on the ROS 2 wire, in any ROS domain: the data keys
    ``<domain>/<topic>/<DDS type>/<hash>`` of its own topics and its ROS node's liveliness
    tokens (fusionrl/robot/ros/names.py), and discovery of the subscribers of the topics it puts."""
    from fusionrl.robot.ros.names import LASER_SCAN, TWIST, UINT8, MsgType, mangle

    def data(topic: str, msgtype: MsgType, type_hash: str | None = None) -> str:
        return f"*/{topic.strip('/')}/{msgtype.dds_name}/{type_hash or msgtype.hash}"

    def tokens(node: str, *entities: tuple[str, str, MsgType]) -> Grant:
        # @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>, and per
        # entity .../<node id>/<entity id>/<MP|MS>/%/%/<node>/<topic>/<type>/<hash>/<qos>
        head = "@ros2_lv/*/*/*/*"
        keys = [f"{head}/NN/%/%/{node}"] + [
            f"{head}/{kind}/%/%/{node}/{mangle(topic)}/{t.dds_name}/{t.hash}/*"
            for kind, topic, t in entities
        ]
        return Grant("ingress", ("liveliness_token",), tuple(keys), rooted=True)

    scans = {s: f"/{s}/scan" for s in SENSORS}
    any_scan = data("/*/scan", LASER_SCAN, "*")  # the policy's one subscription, any hash
    cmd_vel, action = data("/cmd_vel", TWIST), data("/robot/action", UINT8)
    commands_heard = (data("/cmd_vel", TWIST, "*"), data("/robot/action", UINT8, "*"))
    if user.startswith("sensor-"):
        sensor = user.removeprefix("sensor-")
        sensor_user(sensor)  # refuses an unknown sensor
        return [
            *_sender(data(scans[sensor], LASER_SCAN), rooted=True),
            tokens(f"{sensor}_lidar", ("MP", scans[sensor], LASER_SCAN)),
            Grant("egress", ("declare_subscriber",), (any_scan,), rooted=True),
        ]
    if user == "policy":
        return [
            *_receiver(any_scan, rooted=True),
            *_sender(cmd_vel, action, rooted=True),
            tokens(
                "policy",
                ("MP", "/cmd_vel", TWIST),
                ("MP", "/robot/action", UINT8),
                *(("MS", topic, LASER_SCAN) for topic in scans.values()),
            ),
            Grant("egress", ("declare_subscriber",), commands_heard, rooted=True),
        ]
    if user == "plant":
        return [
            *_receiver(*commands_heard, rooted=True),
            tokens("base", ("MS", "/cmd_vel", TWIST), ("MS", "/robot/action", UINT8)),
        ]
    raise SecurityError(f"user {user!r} has no ROS 2 grants; robot users: {', '.join(ROBOT_USERS)}")


ROLE_GRANTS: dict[str, list[Grant]] = {
    # Actors put experience, read weights (the DROP stream and the late-joiner query) and the
    # replay's acknowledgements of their own inserts.
    "actor": actor_grants(),
    # Only the learner puts weights and answers weights/latest; it samples the replay and
    # sends a prioritized replay new priorities.
    "learner": [
        *_sender("weights", "replay/priorities"),
        *_answerer("weights/latest"),
        *_asker("replay/sample", "replay/info"),
        *_announcer("learner"),
        *_TELEMETRY_READER,
    ],
    # Only the replay hears experience (and priorities) and answers replay/sample and info.
    "replay": [
        *_receiver("experience/**", "replay/priorities"),
        *_sender("replay/ack/*"),
        *_answerer("replay/sample", "replay/info"),
        *_announcer("replay"),
        *_TELEMETRY_READER,
    ],
    # The monitor only reads: telemetry and the replay's info.
    "monitor": [*_asker("replay/info"), *_TELEMETRY_READER],
    # The supervisor answers control/actors (and may ask it, as `fusion scale` on its host).
    "supervisor": [
        *_answerer("control/actors"),
        *_asker("control/actors", "replay/info"),
        *_announcer("supervisor"),
        *_TELEMETRY_READER,
    ],
    # The operator runs `fusion scale` and `fusion monitor`: asks control/actors, reads telemetry.
    "operator": [*_asker("control/actors", "replay/info"), *_TELEMETRY_READER],
    # The robot side (robot=True in access_control; the sensor nodes: sensor_grants). Not in
    # ROLE_USERS: a training router holds these users only when asked to.
    # The policy node hears every lidar's scans and (lock-step) clock marks, puts the action,
    # and in lock-step waits on the sensor nodes' tokens.
    "policy": [
        *_receiver("robot/scan/*", "robot/clock/*"),
        *_sender("robot/action"),
        *_announcer("policy"),
        *_DISCOVERY,
        *_LIVELINESS_READER,
    ],
    # The plant puts every lidar's raw frames and the episode reports, hears the actions, and
    # waits for the policy node and the sensor nodes to be alive.
    "plant": [
        *_sender("robot/frame/*", "robot/episode"),
        *_receiver("robot/action"),
        *_announcer("plant"),
        *_DISCOVERY,
        *_LIVELINESS_READER,
    ],
}


def _check_actors(actors: int) -> int:
    if (
        isinstance(actors, bool)
        or not isinstance(actors, int)
        or not 0 <= actors <= MAX_ACTOR_USERS
    ):
        raise SecurityError(f"actors={actors!r}: per-actor users need 0..{MAX_ACTOR_USERS}")
    return actors


def access_control(
    *,
    run: str = "*",
    roles: Sequence[str] = ROLE_USERS,
    users: Mapping[str, str] | None = None,
    actors: int = 0,
    robot: bool = False,
) -> dict[str, Any]:
    """zenoh's ``access_control`` section: default deny, one subject per role's user.

    ``run="*"`` covers every run name (one router per cluster); a run name narrows the keys.
    ``users`` maps a role to its zenoh user name (default: the role's own name). ``actors=N``
    replaces the shared ``actor`` user by N users ``actor-0`` .. ``actor-<N-1>``, each allowed
    its own keys only. ``robot=True`` adds the robot side's users (:data:`ROBOT_USERS`): the
    ``policy`` and ``plant`` and one ``sensor-<s>`` per sensor node, each its own keys only, on
    both wires (:func:`ros_grants`; the ROS keys are not narrowed by ``run``).
    """
    grants = {role: ROLE_GRANTS[role] for role in roles if role in ROLE_GRANTS}
    unknown = [role for role in roles if role not in ROLE_GRANTS]
    if unknown:
        raise SecurityError(f"role {unknown[0]!r} has no grants; known: {', '.join(ROLE_GRANTS)}")
    if _check_actors(actors):
        grants.pop(SHARED_ACTOR, None)
        grants.update({actor_user(i): actor_grants(actor_user(i)) for i in range(actors)})
    if robot:
        grants.update({role: ROLE_GRANTS[role] for role in ("policy", "plant")})
        grants.update({sensor_user(s): sensor_grants(s) for s in SENSORS})
        grants.update({user: [*grants[user], *ros_grants(user)] for user in ROBOT_USERS})
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role, role_grants in grants.items():
        ids = []
        for i, grant in enumerate(role_grants):
            rule_id = f"{role}-{i:02d}-{grant.flow}-{'-'.join(grant.messages)}"
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [grant.flow],
                    "messages": list(grant.messages),
                    "key_exprs": [k if grant.rooted else f"fusion/{run}/{k}" for k in grant.keys],
                }
            )
            ids.append(rule_id)
        user = (users or {}).get(role, role)
        subjects.append({"id": f"{role}-subject", "usernames": [user]})
        policies.append({"id": f"{role}-policy", "rules": ids, "subjects": [f"{role}-subject"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def users_for(
    *, actors: int = 0, roles: Sequence[str] = ROLE_USERS, robot: bool = False
) -> list[str]:
    """The zenoh users of a router: the roles', the shared ``actor`` replaced by N per-actor
    users when ``actors`` is N > 0, and the robot side's (:data:`ROBOT_USERS`) with ``robot``."""
    if not _check_actors(actors):
        users = list(roles)
    else:
        users = [r for r in roles if r != SHARED_ACTOR] + [actor_user(i) for i in range(actors)]
    if robot:
        users += [u for u in ROBOT_USERS if u not in users]
    return users
