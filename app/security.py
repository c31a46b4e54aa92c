"""The secured router: user/password per role, TLS, and access control per role.

Who may do what is one table, :data:`ROLE_GRANTS`, turned into zenoh's ``access_control``
section (rules, subjects by user name, policies, default deny) by :func:`access_control`.
The same function renders ``deploy/zenoh/router-secure.json5`` for the official ``zenohd``
image and configures ``fusion deploy router`` (the Python router), so the file that compose
runs is the file the tests exercise (tests/unit/test_compose.py checks they agree).

Actors have two ways to log in. By default every actor shares the ``actor`` user, which may put
on any ``experience/<id>``: fine for replicas of one compose service, but one actor can then
speak for another. With ``actors=N`` (``fusion deploy router --actors N``, ``fusion deploy
secrets --actors N``) each actor ``actor-<i>`` is a user of its own whose rules name its own
keys only: ``experience/actor-<i>``, ``stats/actor/actor-<i>``, ``alive/actor/actor-<i>`` and
``replay/ack/actor-<i>``; the shared ``actor`` user is then not accepted at all. The replay
refuses a message whose header names another sender than its key (``sender_mismatch``), so
under per-actor users the sender id of every stored transition is the authenticated one.

The robot side (robot/, docs/robot.md) logs in with ``robot=True`` (``fusion deploy router
--robot``, ``fusion deploy secrets --robot``): the users ``policy`` and ``plant`` and one user
per sensor node, ``sensor-robot``, ``sensor-corner1`` and ``sensor-corner2``
(:func:`sensor_user`), each allowed what its process does and nothing more. A sensor node hears
its own lidar's frames (``robot/frame/<s>``) and puts its own scans and lock-step clock marks
(``robot/scan/<s>``, ``robot/clock/<s>``) and its own stats and token
(``stats/sensor/<s>``, ``alive/sensor/<s>``); no sensor credential can speak for another lidar
or put an action. The policy node hears every scan and clock mark and puts ``robot/action``;
the plant puts every frame and ``robot/episode`` and hears ``robot/action``; both watch who is
alive (``fusion.stats.Members``). Robot users read no training telemetry, and no training user
gains a robot key.

``control/actors`` (``fusion scale actors N``) is answered only by the ``supervisor`` user and
asked only by the ``supervisor`` and ``operator`` users: no actor, learner, replay or monitor
credential can change the number of actors.

Passwords never live in a file of the repository: each role's password comes from the
environment variable ``FUSIONRL_<ROLE>_PASSWORD``, a per-actor user's from
``FUSIONRL_ACTOR_<i>_PASSWORD`` (not ``FUSION_...``: that prefix is the settings' namespace,
``FUSION_<SECTION>__<FIELD>``), and the router's ``user:password`` dictionary is written from
them at start.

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

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from fusion.spec import SENSORS

__all__ = [
    "ROBOT_USERS",
    "ROLE_GRANTS",
    "ROLE_USERS",
    "Grant",
    "actor_grants",
    "actor_user",
    "sensor_grants",
    "sensor_user",
    "SecurityError",
    "TlsFiles",
    "access_control",
    "dictionary_text",
    "dump_json5",
    "password_env",
    "make_dev_certificates",
    "passwords_from_env",
    "render_router_json5",
    "router_overlay",
    "users_for",
    "write_dictionary_file",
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


class SecurityError(ValueError):
    """A missing or unusable credential or certificate; the message names it."""


@dataclass(frozen=True)
class Grant:
    """Allow ``messages`` on ``keys`` (relative to ``fusion/<run>/``) in one ``flow``."""

    flow: Flow
    messages: tuple[str, ...]
    keys: tuple[str, ...]


def _sender(*keys: str) -> list[Grant]:
    return [Grant("ingress", ("put",), keys)]


def _receiver(*keys: str) -> list[Grant]:
    return [Grant("ingress", ("declare_subscriber",), keys), Grant("egress", ("put",), keys)]


def _asker(*keys: str) -> list[Grant]:
    return [Grant("ingress", ("query",), keys), Grant("egress", ("reply",), keys)]


def _answerer(*keys: str) -> list[Grant]:
    return [
        Grant("ingress", ("declare_queryable",), keys),
        Grant("egress", ("query",), keys),
        Grant("ingress", ("reply",), keys),
    ]


def _announcer(role: str) -> list[Grant]:
    """Its own stats records and liveliness token (fusion.stats.Announcer)."""
    return [
        *_sender(f"stats/{role}/*"),
        Grant("ingress", ("liveliness_token",), (f"alive/{role}/*",)),
    ]


# Every role learns which subscribers and queryables exist under fusion/<run>/ (key names
# only, no data). Without it zenoh's write-side filtering keeps a declared publisher silent:
# it never hears of a matching subscriber (measured here with fusion.stats.Announcer). The key
# is the broad one because a declaration is matched whole: the monitor's ``stats/**`` is not
# included in ``stats/actor/*``.
_DISCOVERY = [Grant("egress", ("declare_subscriber", "declare_queryable"), ("**",))]

# Who is alive: a liveliness subscriber with history or a liveliness get on alive/**
# (fusion.stats.Members, the healthchecks).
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
    """The zenoh user of one sensor node (robot/sensor_node.py): ``sensor-<sensor>``."""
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
    ``policy`` and ``plant`` and one ``sensor-<s>`` per sensor node, each its own keys only.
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
                    "key_exprs": [f"fusion/{run}/{k}" for k in grant.keys],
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


def password_env(role: str) -> str:
    """The environment variable that holds a role's (or user's) password:
    ``FUSIONRL_LEARNER_PASSWORD``, ``FUSIONRL_ACTOR_3_PASSWORD`` for the user ``actor-3``."""
    return f"FUSIONRL_{role.upper().replace('-', '_')}_PASSWORD"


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


_SECRET = re.compile(r"^[^\s:]{12,256}$")


def passwords_from_env(
    env: Mapping[str, str] | None = None,
    *,
    roles: Sequence[str] = ROLE_USERS,
    actors: int = 0,
    robot: bool = False,
) -> dict[str, str]:
    """Each user's password from ``FUSIONRL_<ROLE>_PASSWORD``; refuse, naming what is missing.

    The users are :func:`users_for`: with ``actors=N``, ``actor-<i>`` from
    ``FUSIONRL_ACTOR_<i>_PASSWORD``; with ``robot``, also ``FUSIONRL_POLICY_PASSWORD``,
    ``FUSIONRL_PLANT_PASSWORD`` and ``FUSIONRL_SENSOR_<S>_PASSWORD``. No defaults: a deployment
    without credentials must not start (issue 7).
    """
    env = os.environ if env is None else env
    roles = users_for(actors=actors, roles=roles, robot=robot)
    missing = [password_env(r) for r in roles if not env.get(password_env(r))]
    if missing:
        raise SecurityError(
            f"missing credential: set {', '.join(missing)} "
            "(e.g. `fusion deploy secrets --env-file .env`, then `set -a; . ./.env`)"
        )
    out = {}
    for role in roles:
        value = env[password_env(role)]
        if not _SECRET.match(value):
            raise SecurityError(
                f"{password_env(role)}: a password needs 12-256 characters, no blanks or ':' "
                f"(got {len(value)} characters)"
            )
        out[role] = value
    return out


def dictionary_text(passwords: Mapping[str, str]) -> str:
    """zenoh's usrpwd dictionary: one ``user:password`` line per user."""
    for user in passwords:
        if not re.match(r"^[A-Za-z0-9_.\-]{1,64}$", user):
            raise SecurityError(f"user name {user!r}: use 1-64 characters from A-Z a-z 0-9 _ . -")
    return "".join(f"{user}:{pw}\n" for user, pw in passwords.items())


def write_dictionary_file(path: str | Path, passwords: Mapping[str, str]) -> Path:
    """Write the dictionary readable by this user only (mode 0600)."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(dictionary_text(passwords))
    os.chmod(path, 0o600)
    return path


@dataclass(frozen=True)
class TlsFiles:
    """The router's side of TLS: the CA that signs clients (mTLS) and its own certificate."""

    root_ca: str
    certificate: str
    private_key: str

    @classmethod
    def from_dir(cls, certs_dir: str | Path) -> TlsFiles:
        """The layout ``fusion certs DIR`` writes: ca.pem, router.pem, router-key.pem."""
        d = Path(certs_dir)
        files = cls(str(d / "ca.pem"), str(d / "router.pem"), str(d / "router-key.pem"))
        for p in (files.root_ca, files.certificate, files.private_key):
            if not Path(p).is_file():
                raise SecurityError(f"TLS file {p} does not exist: run `fusion certs {d}` first")
        return files


def router_overlay(
    *,
    dictionary_file: str,
    tls: TlsFiles | None = None,
    mtls: bool = False,
    run: str = "*",
    actors: int = 0,
    robot: bool = False,
) -> dict[str, Any]:
    """The zenoh keys a secured router sets over its plain configuration (``actors``: per-actor
    users, ``robot``: the robot side's users, :func:`access_control`).

    With TLS, shared memory is off: its payloads bypass the TLS encryption (docs/architecture.md,
    "Security").
    """
    overlay: dict[str, Any] = {
        "transport/auth/usrpwd/dictionary_file": dictionary_file,
        "access_control": access_control(run=run, actors=actors, robot=robot),
    }
    if tls is not None:
        overlay["transport/link/tls/root_ca_certificate"] = tls.root_ca
        overlay["transport/link/tls/listen_certificate"] = tls.certificate
        overlay["transport/link/tls/listen_private_key"] = tls.private_key
        overlay["transport/link/tls/enable_mtls"] = mtls
        overlay["transport/shared_memory/enabled"] = False
    elif mtls:
        raise SecurityError("mtls needs TLS files (fusion certs DIR)")
    return overlay


def render_router_json5(
    *,
    listen: Sequence[str] = ("tls/0.0.0.0:7447",),
    certs_dir: str = "/certs",
    dictionary_file: str = "/run/fusion/usrpwd.txt",
) -> str:
    """The complete zenohd config of compose's router (deploy/zenoh/router-secure.json5)."""
    tls = TlsFiles(f"{certs_dir}/ca.pem", f"{certs_dir}/router.pem", f"{certs_dir}/router-key.pem")
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "shared_memory": {"enabled": False},
            "auth": {"usrpwd": {"dictionary_file": dictionary_file}},
            "link": {
                "tls": {
                    "root_ca_certificate": tls.root_ca,
                    "listen_certificate": tls.certificate,
                    "listen_private_key": tls.private_key,
                    "enable_mtls": False,
                }
            },
        },
        "access_control": access_control(),
    }
    header = (
        "// Secured zenohd router of docker-compose.yml: TLS, user/password per role, access\n"
        "// control per role (default deny). GENERATED by `fusion deploy render-router-config`\n"
        "// from app/security.py; edit the table there, not this file.\n"
        "// The usrpwd dictionary is written from FUSIONRL_<ROLE>_PASSWORD at container start\n"
        "// (deploy/zenoh/router-entrypoint.sh); certificates come from `fusion certs`.\n"
    )
    return header + dump_json5(conf) + "\n"


def dump_json5(obj: Any, indent: int = 0) -> str:
    """JSON (valid JSON5) that a person can read: one ACL rule per line, not one value."""
    pad = "  " * (indent + 1)
    if isinstance(obj, dict) and any(isinstance(v, dict | list) for v in obj.values()):
        items = [f"{pad}{json.dumps(k)}: {dump_json5(v, indent + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + "  " * indent + "}"
    if isinstance(obj, list) and any(isinstance(v, dict) for v in obj):
        items = [f"{pad}{json.dumps(v)}" for v in obj]
        return "[\n" + ",\n".join(items) + "\n" + "  " * indent + "]"
    return json.dumps(obj)


def make_dev_certificates(
    out_dir: str | Path,
    *,
    hosts: Sequence[str] = (),
    days: int = 365,
    force: bool = False,
) -> dict[str, Path]:
    """A development CA and, signed by it, a router (server) and a client certificate.

    Files: ``ca.pem`` ``ca-key.pem`` ``router.pem`` ``router-key.pem`` ``client.pem``
    ``client-key.pem``; keys are mode 0600. The router certificate names ``router`` (its
    compose service), ``localhost``, 127.0.0.1, ::1 and every entry of ``hosts`` (a DNS name
    or an IP address): zenoh verifies the name a client connects to. ECDSA P-256 keys.
    For production, use certificates from your own CA; this one is for trying things out.
    """
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if days < 1:
        raise SecurityError(f"days={days}: a certificate must be valid at least one day")
    out = Path(out_dir)
    names = ("ca", "router", "client")
    paths = {n: out / f"{n}.pem" for n in names} | {f"{n}-key": out / f"{n}-key.pem" for n in names}
    existing = [str(p) for p in paths.values() if p.exists()]
    if existing and not force:
        raise SecurityError(f"{existing[0]} exists; pass --force to replace the certificates")
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fusionrl development"),
                x509.NameAttribute(NameOID.COMMON_NAME, cn),
            ]
        )

    def save(stem: str, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey) -> None:
        paths[stem].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        key_path = paths[f"{stem}-key"]
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(
                key.private_bytes(
                    serialization.Encoding.PEM,
                    serialization.PrivateFormat.PKCS8,
                    serialization.NoEncryption(),
                )
            )
        os.chmod(key_path, 0o600)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("fusionrl development CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    save("ca", ca, ca_key)

    def leaf(cn: str, usage: x509.ObjectIdentifier, sans: list[x509.GeneralName]) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
        )
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        save(cn, builder.sign(ca_key, hashes.SHA256()), key)

    sans: list[x509.GeneralName] = []
    for host in ("router", "localhost", "127.0.0.1", "::1", *hosts):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    leaf("router", ExtendedKeyUsageOID.SERVER_AUTH, sans)
    leaf("client", ExtendedKeyUsageOID.CLIENT_AUTH, [x509.DNSName("fusion-client")])
    return paths
