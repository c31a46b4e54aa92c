"""A real multi-host cluster on one machine: every role in its own network namespace.

Six emulated hosts (router, replay, learner, two actors, an observer) each get a network
namespace with one interface ``eth0`` and its own address in 10.77.0.0/24; a seventh namespace
plays the switch (a bridge joined to every host by a veth pair). Nothing touches the host's own
network namespace. The roles run as their real CLIs (`fusion deploy router` secured with TLS,
user/password and access control; `fusion replay`, `fusion learner`, `fusion actor`) and connect
to ``tls/10.77.0.1:7447``. The test trains briefly, cuts one actor's link
(``ip link set eth0 down`` in its namespace), checks that training goes on, restores the link
and checks that the actor rejoins. Root only (network namespaces); skipped otherwise.

The observer streams stats records and liveliness changes as JSON lines (monitor
credentials); `fusion monitor --once --json` takes the final snapshot from the same host.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import pytest
from conftest import REPO, child_env, fusion_argv

from fusionrl.app.security import ROLE_USERS, make_dev_certificates, password_env

pytestmark = [pytest.mark.integration, pytest.mark.netns]

SUBNET = "10.77.0"
HOSTS = {  # host -> last octet of its address
    "router": 1,
    "replay": 2,
    "learner": 3,
    "actor1": 11,
    "actor2": 12,
    "observer": 20,
}
PORT = 7447
TCP_RETRIES2 = 5  # docker-compose.yml: sysctls net.ipv4.tcp_retries2
ENDPOINT = f"tls/{SUBNET}.{HOSTS['router']}:{PORT}"
RUN = "netns"
PASSWORDS = {role: f"{role}-netns-pw-0123456789" for role in ROLE_USERS}

CONFIG = """
[replay]
capacity = 20000
min_size_to_sample = 200

[learner]
total_updates = 1000000
threads = 1
publish_period_updates = 20
checkpoint_period_s = 1000.0

[actor]
num_envs = 4
max_env_steps_per_s = 200.0
publish_batch = 64
weights_poll_s = 1.0
"""

# zenoh leases: a cut link is noticed after 3 s instead of the default 10 s (docs/architecture.md,
# "Reconnects and liveliness").
LEASE_JSON5 = "{ transport: { link: { tx: { lease: 3000, keep_alive: 4 } } } }"

OBSERVER = r"""
import json, sys, threading
from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session

lock = threading.Lock()
def emit(obj):
    with lock:
        print(json.dumps(obj), flush=True)

settings = load_settings()
keys = Keys(settings.zenoh.run)
with open_session(settings.zenoh) as z:
    subs = [
        z.declare_subscriber(keys.stats_all, lambda s: emit(
            {"stats": str(s.key_expr), "record": json.loads(s.payload.to_bytes())})),
        z.liveliness().declare_subscriber(keys.alive_all, lambda s: emit(
            {"alive": str(s.key_expr), "kind": str(s.kind)}), history=True),
    ]
    emit({"ready": True})
    sys.stdin.read()  # until the test closes our stdin
    for sub in subs:
        sub.undeclare()
"""


def _skip_reason() -> str | None:
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "needs root (ip netns add); run the suite as root to emulate hosts"
    if shutil.which("ip") is None:
        return "needs iproute2 (the ip command)"
    probe = f"fzprobe{os.getpid()}"
    done = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if done.returncode != 0:
        return f"cannot create a network namespace here: {done.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


def _sysctl(ns: str, key: str, value: int) -> None:
    done = subprocess.run(
        ["ip", "netns", "exec", ns, "sysctl", "-q", "-w", f"{key}={value}"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if done.returncode != 0:
        raise RuntimeError(f"sysctl {key}={value} in {ns}: {done.stderr.strip()}")


class Lab:
    """The namespaces, bridge and veth pairs; :meth:`destroy` removes every one of them."""

    def __init__(self, hosts: dict[str, int]) -> None:
        tag = f"fz{os.getpid() % 100000}"
        self.switch = f"{tag}-sw"
        self.ns = {host: f"{tag}-{host}" for host in hosts}
        self.hosts = hosts
        self.created: list[str] = []

    def build(self) -> None:
        for name in (self.switch, *self.ns.values()):
            _ip("netns", "add", name)
            self.created.append(name)
            _ip("-n", name, "link", "set", "lo", "up")
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for i, (host, octet) in enumerate(self.hosts.items()):
            port = f"p{i}"
            # Both ends are made inside our namespaces: the host's namespace never sees them.
            _ip(
                "-n",
                self.switch,
                "link",
                "add",
                port,
                "type",
                "veth",
                "peer",
                "name",
                "eth0",
                "netns",
                self.ns[host],
            )
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", self.ns[host], "addr", "add", f"{SUBNET}.{octet}/24", "dev", "eth0")
            _ip("-n", self.ns[host], "link", "set", "eth0", "up")
            # As docker-compose.yml sets per container: a peer that vanished with data in
            # flight is dropped after ~13 s of retransmissions, not ~15 min (zenoh's lease
            # alone does not close a link whose socket write is stuck; measured here).
            _sysctl(self.ns[host], "net.ipv4.tcp_retries2", TCP_RETRIES2)

    def link(self, host: str, up: bool) -> None:
        _ip("-n", self.ns[host], "link", "set", "eth0", "up" if up else "down")

    def exec_cmd(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def destroy(self) -> None:
        for name in reversed(self.created):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)
        self.created.clear()


@dataclass
class Observed:
    """What the observer has reported: newest stats per (role, id), liveliness history."""

    stats: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    alive: dict[str, bool] = field(default_factory=dict)
    joins: dict[str, int] = field(default_factory=dict)
    leaves: dict[str, int] = field(default_factory=dict)
    ready: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def feed(self, stream: IO[str]) -> None:
        for line in stream:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self.lock:
                if msg.get("ready"):
                    self.ready = True
                elif "stats" in msg:
                    parts = msg["stats"].split("/")
                    self.stats[(parts[-2], parts[-1])] = msg["record"]
                elif "alive" in msg:
                    ident = "/".join(msg["alive"].split("/")[-2:])
                    joined = "PUT" in msg["kind"].upper()
                    self.alive[ident] = joined
                    counter = self.joins if joined else self.leaves
                    counter[ident] = counter.get(ident, 0) + 1

    def stat(self, role: str, ident: str, key: str) -> Any:
        with self.lock:
            return (self.stats.get((role, ident)) or {}).get(key)

    def is_alive(self, ident: str) -> bool:
        with self.lock:
            return self.alive.get(ident, False)


def _wait(what: str, cond: Callable[[], Any], timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@dataclass
class Cluster:
    lab: Lab
    seen: Observed
    logs: Path
    env: dict[str, str]

    def steps(self) -> int:
        return int(self.seen.stat("learner", "learner", "learner/learner_steps") or 0)

    def env_steps(self, actor: str) -> int:
        return int(self.seen.stat("actor", actor, "actor/env_steps") or 0)

    def log_tail(self) -> str:
        with self.seen.lock:
            state = (
                f"alive={self.seen.alive} joins={self.seen.joins} leaves={self.seen.leaves}\n"
                f"stats_time_s={ {k: v.get('time_s') for k, v in self.seen.stats.items()} }\n"
                f"now_s={time.time()}"
            )
        sockets = subprocess.run(
            self.lab.exec_cmd("router", ["ss", "-tnoi"]), capture_output=True, text=True
        ).stdout
        return (
            state
            + f"\nrouter sockets:\n{sockets}\n"
            + "\n".join(
                f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}"
                for p in sorted(self.logs.iterdir())
            )
        )


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    work = tmp_path_factory.mktemp("netns")
    logs = work / "logs"
    logs.mkdir()
    certs = work / "certs"
    make_dev_certificates(certs, hosts=[f"{SUBNET}.{HOSTS['router']}"])
    config = work / "cluster.toml"
    config.write_text(CONFIG)
    lease = work / "lease.json5"
    lease.write_text(LEASE_JSON5)
    base = {k: v for k, v in child_env().items() if not k.startswith("FUSIONRL_")}
    base["FUSION_ZENOH__ZENOH_CONFIG_FILE"] = str(lease)
    base["FUSION_ZENOH__TLS_ROOT_CA"] = str(certs / "ca.pem")
    base["FUSION_ZENOH__OPEN_TIMEOUT_S"] = "30"
    base["PYTHONPATH"] = str(REPO)

    lab = Lab(HOSTS)
    procs: list[subprocess.Popen[Any]] = []
    files: list[IO[Any]] = []

    def start(
        host: str, role: str, argv: list[str], extra: dict[str, str] | None = None, **kw: Any
    ) -> subprocess.Popen[Any]:
        env = {**base, **(extra or {})}
        if role == "router":
            env.update({password_env(r): pw for r, pw in PASSWORDS.items()})
        else:
            env.update({"FUSION_ZENOH__USER": role, "FUSION_ZENOH__PASSWORD": PASSWORDS[role]})
        if "stdout" not in kw:
            out = open(logs / f"{host}.log", "wb")  # noqa: SIM115 - closed in finally
            files.append(out)
            kw.update(stdout=out, stderr=subprocess.STDOUT)
        proc = subprocess.Popen(
            lab.exec_cmd(host, [sys.executable, *argv]), env=env, start_new_session=True, **kw
        )
        procs.append(proc)
        return proc

    fusion = ["-m", "fusionrl"]
    common = ["--run", RUN, "--config", str(config)]
    try:
        lab.build()
        start(
            "router",
            "router",
            [*fusion, "deploy", "router", "--listen", ENDPOINT, "--certs", str(certs)],
        )
        connect = ["--connect", ENDPOINT]
        start("replay", "replay", [*fusion, "replay", *common, *connect])
        start("learner", "learner", [*fusion, "learner", *common, *connect])
        for i, host in enumerate(("actor1", "actor2"), start=1):
            start(
                host,
                "actor",
                [*fusion, "actor", *common, *connect, "--index", str(i), "--id", f"actor-{i}"],
            )
        err = open(logs / "observer.err", "wb")  # noqa: SIM115 - closed in finally
        files.append(err)
        observer = start(
            "observer",
            "monitor",
            ["-c", OBSERVER],
            {"FUSION_ZENOH__RUN": RUN, "FUSION_ZENOH__CONNECT": ENDPOINT},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
        seen = Observed()
        threading.Thread(target=seen.feed, args=(observer.stdout,), daemon=True).start()
        cluster = Cluster(lab, seen, logs, base)
        try:
            _wait("the observer's session", lambda: seen.ready, 60)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n{cluster.log_tail()}") from exc
        yield cluster
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                with_stdin = proc.stdin
                if with_stdin is not None:
                    with_stdin.close()
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        for proc in reversed(procs):
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        for f in files:
            f.close()
        lab.destroy()


def test_training_across_hosts_survives_an_actor_link_cut(cluster: Cluster) -> None:
    seen = cluster.seen

    def replay(key: str) -> int:
        return int(seen.stat("replay", "replay", f"replay/{key}") or 0)

    def version(actor: str) -> int:
        return int(seen.stat("actor", actor, "actor/weights_version") or 0)

    actors = ("actor-1", "actor-2")
    try:
        # 1. A short training across the emulated hosts.
        _wait("replay >= 200 transitions", lambda: replay("size") >= 200, 120)
        first = _wait("the learner's first updates", cluster.steps, 90)
        _wait("both actors on learned weights", lambda: all(version(a) > 0 for a in actors), 90)
        _wait("the learner advancing", lambda: cluster.steps() > first + 20, 60)

        # 2. Cut actor 1's link: it is seen leaving, and training goes on without it.
        cluster.lab.link("actor1", up=False)
        _wait("actor-1 seen leaving", lambda: not seen.is_alive("actor/actor-1"), 30)
        steps_cut, actor2_cut = cluster.steps(), cluster.env_steps("actor-2")
        inserted_cut = replay("inserted_transitions")
        _wait("the learner advancing", lambda: cluster.steps() > steps_cut + 20, 60)
        _wait("actor-2 acting", lambda: cluster.env_steps("actor-2") > actor2_cut + 100, 30)
        _wait("replay filling", lambda: replay("inserted_transitions") > inserted_cut, 30)
        actor1_cut, version_cut = cluster.env_steps("actor-1"), version("actor-1")

        # 3. The link returns: actor 1 rejoins, reports again and catches up on weights.
        cluster.lab.link("actor1", up=True)
        _wait("actor-1 rejoining", lambda: seen.is_alive("actor/actor-1"), 60)
        _wait("actor-1 progress", lambda: cluster.env_steps("actor-1") > actor1_cut, 30)
        _wait("actor-1 on newer weights", lambda: version("actor-1") > version_cut, 60)
        assert seen.joins["actor/actor-1"] >= 2 and seen.leaves["actor/actor-1"] >= 1
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{cluster.log_tail()}") from exc

    # 4. `fusion monitor --once --json` from the observer's host sees every role.
    env = dict(cluster.env)
    env.update({"FUSION_ZENOH__USER": "monitor", "FUSION_ZENOH__PASSWORD": PASSWORDS["monitor"]})
    done = subprocess.run(
        cluster.lab.exec_cmd(
            "observer",
            fusion_argv(
                "monitor",
                "--run",
                RUN,
                "--connect",
                ENDPOINT,
                "--once",
                "--json",
                "--timeout-s",
                "15",
            ),
        ),
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert done.returncode == 0, done.stderr
    snap = json.loads(done.stdout)
    assert {"replay", "learner", "actor"} <= set(snap["roles"]), snap.keys()
    assert {"actor-1", "actor-2"} <= set(snap["roles"]["actor"])
