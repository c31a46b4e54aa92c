"""Stats records and liveliness: every service announces itself and publishes ~1 Hz.

A stats record is a flat JSON object whose keys are namespaced by role
(``replay/size``, ``learner/updates_per_s``; the glossary is docs/stats.md), plus ``role``,
``id`` and ``time_s``.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from typing import Any

import zenoh

from fusionrl.core.keys import Keys

__all__ = [
    "Announcer",
    "Members",
    "host_cpu_seconds",
    "process_cpu_seconds",
    "resident_memory_bytes",
]


class Announcer:
    """Holds a role's liveliness token and publishes its stats records."""

    def __init__(self, session: zenoh.Session, keys: Keys, *, role: str, ident: str) -> None:
        self.role = role
        self.ident = ident
        self._session = session
        self._stats_key = keys.stats(role, ident)
        self._token = session.liveliness().declare_token(keys.alive(role, ident))
        self._publisher = session.declare_publisher(
            self._stats_key, congestion_control=zenoh.CongestionControl.DROP
        )
        self._last_s = 0.0

    def publish(self, record: dict[str, Any]) -> None:
        body = {"role": self.role, "id": self.ident, "pid": os.getpid(), "time_s": time.time()}
        body.update(record)
        self._publisher.put(json.dumps(body))
        self._last_s = time.monotonic()

    def due(self, period_s: float) -> bool:
        return time.monotonic() - self._last_s >= period_s

    def close(self) -> None:
        self._publisher.undeclare()
        self._token.undeclare()


class Members:
    """Who holds a liveliness token in one run: the (role, id) pairs of ``alive/**``, thread-safe.

    :meth:`on_sample` takes a liveliness sample (a put: joined; a delete: left) and ignores keys
    that are not a role and id of this run. :meth:`subscribe` declares the subscriber itself,
    with history, so members that joined before count; a caller that declares its own passes
    ``on_sample`` as the handler. ``changed`` is set at every change.
    """

    def __init__(self, keys: Keys) -> None:
        self._keys = keys
        self._lock = threading.Lock()
        self._members: set[tuple[str, str]] = set()
        self._sub: Any = None
        self.changed = threading.Event()

    @classmethod
    def subscribe(cls, session: zenoh.Session, keys: Keys) -> Members:
        members = cls(keys)
        members._sub = session.liveliness().declare_subscriber(
            keys.alive_all, members.on_sample, history=True
        )
        return members

    def on_sample(self, sample: Any) -> None:
        try:
            member = self._keys.parse_role_id(str(sample.key_expr))
        except ValueError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._members.discard(member)
            else:
                self._members.add(member)
        self.changed.set()

    def has(self, role: str, ident: str) -> bool:
        with self._lock:
            return (role, ident) in self._members

    def ids(self, role: str) -> list[str]:
        """The ids of ``role`` that hold a token now, sorted."""
        with self._lock:
            return sorted(ident for r, ident in self._members if r == role)

    def wait_for(
        self, members: list[tuple[str, str]], timeout_s: float, stop: threading.Event
    ) -> list[tuple[str, str]]:
        """Wait until every one of ``members`` is alive; returns those still missing at the
        timeout (or when ``stop`` is set)."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [m for m in members if not self.has(*m)]
            if not missing or stop.is_set() or time.monotonic() > deadline:
                return missing
            self.changed.clear()
            self.changed.wait(min(0.1, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        if self._sub is not None:
            with contextlib.suppress(Exception):  # the session may already be closed
                self._sub.undeclare()
            self._sub = None


def resident_memory_bytes() -> int:
    """Resident set size of this process, from /proc (Linux)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


def process_cpu_seconds(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) process ``pid`` has used, from
    /proc/<pid>/stat (Linux); None when it is gone or unreadable."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = (
                f.read().rsplit(")", 1)[1].split()
            )  # after the command name, which may hold spaces
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime
    except (OSError, ValueError, IndexError):
        return None


def host_cpu_seconds() -> tuple[float, float] | None:
    """(busy, total) CPU seconds of the whole machine since boot, all cores, from /proc/stat
    (busy: every state but idle and iowait); None where it is unreadable."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    hz = os.sysconf("SC_CLK_TCK")
    total = sum(ticks[:8])  # user nice system idle iowait irq softirq steal (guest is in user)
    return (total - ticks[3] - ticks[4]) / hz, total / hz
