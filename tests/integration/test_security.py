"""The secured router (`fusion deploy router`): user/password, TLS, access control per role.

One router for the module, on a free loopback port with TLS; each test opens client sessions
with a role's credentials, as the roles do (fusionrl.core.session.open_session).
"""

from __future__ import annotations

import contextlib
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from conftest import child_env, free_port, fusion_argv, stop_process, wait_port

from fusionrl.app.security import ROLE_USERS, make_dev_certificates, password_env
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.stats import Announcer

pytestmark = pytest.mark.integration

KEYS = Keys("sec")
PASSWORDS = {role: f"{role}-pw-0123456789" for role in ROLE_USERS}


def _router_env(passwords: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in child_env().items() if not k.startswith("FUSIONRL_")}
    env.update({password_env(role): pw for role, pw in passwords.items()})
    return env


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """(tls endpoint, certs folder) of a secured `fusion deploy router` subprocess."""
    certs = tmp_path_factory.mktemp("certs")
    make_dev_certificates(certs)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    proc = subprocess.Popen(
        fusion_argv("deploy", "router", "--listen", endpoint, "--certs", str(certs)),
        env=_router_env(PASSWORDS),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        wait_port(port)
        yield endpoint, certs
    finally:
        stop_process(proc)


def _cfg(
    secured: tuple[str, Path], user: str | None, password: str | None, **kw: object
) -> ZenohConfig:
    endpoint, certs = secured
    fields: dict[str, object] = {
        "run": KEYS.run,
        "connect": (endpoint,),
        "user": user,
        "password": password,
        "tls_root_ca": str(certs / "ca.pem"),
        "open_timeout_s": 5.0,
    }
    fields.update(kw)
    return ZenohConfig(**fields)  # type: ignore[arg-type]


def _as(secured: tuple[str, Path], role: str) -> contextlib.AbstractContextManager[zenoh.Session]:
    return open_session(_cfg(secured, role, PASSWORDS[role]))


def _wait(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _answer(session: zenoh.Session, key: str, payload: bytes) -> zenoh.Queryable:
    return session.declare_queryable(key, lambda q: q.reply(key, payload))


def _get(session: zenoh.Session, selector: str, timeout_s: float = 1.5) -> list[bytes]:
    return [
        r.ok.payload.to_bytes()
        for r in session.get(selector, timeout=timeout_s)
        if r.ok is not None
    ]


@pytest.mark.parametrize(
    ("case", "overrides"),
    [
        ("no credentials", {"user": None, "password": None}),
        ("wrong password", {"user": "actor", "password": "not-the-password-0"}),
        ("unknown user", {"user": "mallory", "password": PASSWORDS["actor"]}),
        ("plain tcp to the tls port", {"tcp": True}),
        ("tls without the CA", {"tls_root_ca": None}),
    ],
)
def test_refused(secured: tuple[str, Path], case: str, overrides: dict[str, object]) -> None:
    endpoint, _ = secured
    kw = dict(overrides)
    user = kw.pop("user", "actor")
    password = kw.pop("password", PASSWORDS["actor"])
    if kw.pop("tcp", False):
        kw["connect"] = (endpoint.replace("tls/", "tcp/"),)
    kw.setdefault("open_timeout_s", 1.0)  # a refusal waits out the whole open timeout
    cfg = _cfg(secured, user, password, **kw)  # type: ignore[arg-type]
    with pytest.raises(zenoh.ZError), open_session(cfg):
        pytest.fail(f"{case}: the router accepted the session")


def test_training_traffic_flows(secured: tuple[str, Path]) -> None:
    """Experience, weights (put and latest), samples, priorities, info, stats and liveliness
    all pass."""
    experience: list[bytes] = []
    priorities: list[bytes] = []
    weights: list[bytes] = []
    stats: list[str] = []
    alive: list[str] = []
    with (
        _as(secured, "replay") as replay,
        _as(secured, "learner") as learner,
        _as(secured, "actor") as actor,
        _as(secured, "monitor") as monitor,
    ):
        subs = [
            replay.declare_subscriber(
                KEYS.experience_all, lambda s: experience.append(s.payload.to_bytes())
            ),
            actor.declare_subscriber(KEYS.weights, lambda s: weights.append(s.payload.to_bytes())),
            replay.declare_subscriber(
                KEYS.replay_priorities, lambda s: priorities.append(s.payload.to_bytes())
            ),
            monitor.declare_subscriber(KEYS.stats_all, lambda s: stats.append(str(s.key_expr))),
            monitor.liveliness().declare_subscriber(
                KEYS.alive_all, lambda s: alive.append(str(s.key_expr)), history=True
            ),
        ]
        queryables = [
            _answer(replay, KEYS.replay_sample, b"batch"),
            _answer(replay, KEYS.replay_info, b'{"size": 1}'),
            _answer(learner, KEYS.weights_latest, b"w1"),
        ]
        announcers = [
            Announcer(s, KEYS, role=role, ident="x1")
            for s, role in ((replay, "replay"), (learner, "learner"), (actor, "actor"))
        ]
        try:
            time.sleep(0.3)  # declarations reach the router
            actor.put(
                KEYS.experience("a1"), b"exp", congestion_control=zenoh.CongestionControl.BLOCK
            )
            learner.put(KEYS.weights, b"w1")
            learner.put(KEYS.replay_priorities, b"p1")
            actor.put(KEYS.replay_priorities, b"forged")  # only the learner may send priorities
            for a in announcers:
                a.publish({"ok": 1})
            assert _wait(lambda: experience == [b"exp"]), experience
            assert _wait(lambda: weights == [b"w1"]), weights
            assert _wait(lambda: priorities == [b"p1"]), priorities
            assert _get(actor, KEYS.weights_latest) == [b"w1"]
            assert _get(learner, KEYS.replay_sample + "?batch_size=32;num_batches=16") == [b"batch"]
            assert _get(monitor, KEYS.replay_info) == [b'{"size": 1}']
            assert _wait(lambda: len(stats) == 3), stats
            assert _wait(lambda: len(set(alive)) == 3), alive
            assert priorities == [b"p1"]  # the actor's never arrived
        finally:
            for a in announcers:
                a.close()
            for q in queryables:
                q.undeclare()
            for sub in subs:
                sub.undeclare()


def test_actor_cannot_forge_weights_or_samples(secured: tuple[str, Path]) -> None:
    """An actor's put on weights and its answers on replay/sample and weights/latest vanish."""
    seen: list[bytes] = []
    with (
        _as(secured, "actor") as rogue,
        _as(secured, "actor") as honest,
        _as(secured, "learner") as learner,
        _as(secured, "replay") as replay,
    ):
        sub = honest.declare_subscriber(KEYS.weights, lambda s: seen.append(s.payload.to_bytes()))
        forged = [
            _answer(rogue, KEYS.replay_sample, b"forged"),
            _answer(rogue, KEYS.weights_latest, b"forged"),
        ]
        try:
            time.sleep(0.3)
            rogue.put(KEYS.weights, b"forged")
            assert _get(learner, KEYS.replay_sample) == []  # no replay yet: nobody may answer
            real = [
                _answer(replay, KEYS.replay_sample, b"real"),
                _answer(learner, KEYS.weights_latest, b"real"),
            ]
            time.sleep(0.3)
            learner.put(KEYS.weights, b"real")
            assert _wait(lambda: seen == [b"real"]), seen  # the learner's arrives, not the forgery
            assert _get(learner, KEYS.replay_sample) == [b"real"]
            assert _get(honest, KEYS.weights_latest) == [b"real"]
            for q in real:
                q.undeclare()
        finally:
            for q in forged:
                q.undeclare()
            sub.undeclare()


def test_monitor_only_reads(secured: tuple[str, Path]) -> None:
    """The monitor's puts on experience, weights or stats never reach anyone."""
    experience: list[bytes] = []
    weights: list[bytes] = []
    stats: list[str] = []
    with (
        _as(secured, "monitor") as monitor,
        _as(secured, "replay") as replay,
        _as(secured, "actor") as actor,
        _as(secured, "supervisor") as supervisor,
    ):
        subs = [
            replay.declare_subscriber(
                KEYS.experience_all, lambda s: experience.append(s.payload.to_bytes())
            ),
            actor.declare_subscriber(KEYS.weights, lambda s: weights.append(s.payload.to_bytes())),
            supervisor.declare_subscriber(KEYS.stats_all, lambda s: stats.append(str(s.key_expr))),
        ]
        try:
            time.sleep(0.3)
            monitor.put(KEYS.experience("m"), b"forged")
            monitor.put(KEYS.weights, b"forged")
            monitor.put(KEYS.stats("actor", "m"), b"{}")
            actor.put(KEYS.stats("actor", "a1"), b"{}")  # the control: the actor's own stats pass
            assert _wait(lambda: stats == [KEYS.stats("actor", "a1")]), stats
            time.sleep(0.3)
            assert (experience, weights) == ([], [])
        finally:
            for sub in subs:
                sub.undeclare()


def test_without_credentials_the_router_refuses_to_start(monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    for role, pw in PASSWORDS.items():
        monkeypatch.setenv(password_env(role), pw)
    monkeypatch.delenv(password_env("learner"))
    port = free_port()
    result = CliRunner().invoke(app, ["deploy", "router", "--listen", f"tcp/127.0.0.1:{port}"])
    assert result.exit_code == 2, result.output
    assert "FUSIONRL_LEARNER_PASSWORD" in result.output
    assert "FUSIONRL_ACTOR_PASSWORD" not in result.output

    monkeypatch.setenv(password_env("learner"), PASSWORDS["learner"])
    result = CliRunner().invoke(app, ["deploy", "router", "--listen", f"tls/127.0.0.1:{port}"])
    assert result.exit_code == 2, result.output
    assert "--certs" in result.output


def test_compose_router_config_file_works_as_is(tmp_path: Path) -> None:
    """deploy/zenoh/router-secure.json5 (what zenohd runs in compose), paths moved to tmp."""
    certs = tmp_path / "certs"
    make_dev_certificates(certs)
    dictionary = tmp_path / "usrpwd.txt"
    dictionary.write_text("".join(f"{r}:{pw}\n" for r, pw in PASSWORDS.items()))
    source = Path(__file__).resolve().parents[2] / "deploy" / "zenoh" / "router-secure.json5"
    text = source.read_text().replace("/certs/", f"{certs}/")
    conf_file = tmp_path / "router-secure.json5"
    conf_file.write_text(text.replace("/run/fusion/usrpwd.txt", str(dictionary)))
    port = free_port()
    env = _router_env({}) | {"FUSION_ZENOH__ZENOH_CONFIG_FILE": str(conf_file)}
    proc = subprocess.Popen(
        fusion_argv("router", "--listen", f"tls/127.0.0.1:{port}"),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        wait_port(port)
        here = (f"tls/127.0.0.1:{port}", certs)
        with (
            _as(here, "learner") as learner,
            _as(here, "actor") as actor,
            _as(here, "actor") as rogue,
        ):
            got: list[bytes] = []
            sub = actor.declare_subscriber(KEYS.weights, lambda s: got.append(s.payload.to_bytes()))
            time.sleep(0.3)
            rogue.put(KEYS.weights, b"forged")  # another session: its own would deliver locally
            learner.put(KEYS.weights, b"real")
            assert _wait(lambda: got == [b"real"]), got
            sub.undeclare()
        bad = _cfg(here, "learner", "not-the-password-0", open_timeout_s=1.0)
        with pytest.raises(zenoh.ZError), open_session(bad):
            pytest.fail("wrong password accepted")
    finally:
        stop_process(proc)


def test_mutual_tls_demands_a_client_certificate(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    make_dev_certificates(certs)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    proc = subprocess.Popen(
        fusion_argv("deploy", "router", "--listen", endpoint, "--certs", str(certs), "--mtls"),
        env=_router_env(PASSWORDS),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        wait_port(port)
        here = (endpoint, certs)
        with_cert = _cfg(
            here,
            "learner",
            PASSWORDS["learner"],
            tls_connect_certificate=str(certs / "client.pem"),
            tls_connect_private_key=str(certs / "client-key.pem"),
            tls_mtls=True,
        )
        with open_session(with_cert) as session:
            assert session.zid()
        without = _cfg(here, "learner", PASSWORDS["learner"], open_timeout_s=1.0)
        with pytest.raises(zenoh.ZError), open_session(without):
            pytest.fail("mTLS router accepted a client without a certificate")
    finally:
        stop_process(proc)
