"""What the robot side's processes share on zenoh: who is alive, and how they publish.

Delivery: in **real-time** mode every robot key is published with congestion control DROP, as a
control loop must never wait on a slow reader (docs/architecture.md, Delivery); what is late is
worthless at 10 Hz anyway. In **lock-step** mode the keys are BLOCK and reliable: the virtual
clock stands still while a message is in flight, so nothing may be dropped by the transport
(only the link model loses scans, on purpose).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import zenoh

from fusion.keys import Keys

__all__ = ["Alive", "declare_publisher", "wait_matching"]


def declare_publisher(session: zenoh.Session, key: str, *, lockstep: bool) -> Any:
    if lockstep:
        return session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)


def wait_matching(publisher: Any, timeout_s: float, stop: threading.Event) -> bool:
    """Wait until ``publisher`` has a subscriber (zenoh drops a put nobody matches)."""
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        if stop.is_set() or time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


class Alive:
    """The members of a run that hold a liveliness token (a subscriber with history)."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self._keys = keys
        self._lock = threading.Lock()
        self._members: set[tuple[str, str]] = set()
        self.changed = threading.Event()
        self._sub = session.liveliness().declare_subscriber(
            keys.alive_all, self._on_alive, history=True
        )

    def _on_alive(self, sample: Any) -> None:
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

    def wait_for(
        self, members: list[tuple[str, str]], timeout_s: float, stop: threading.Event
    ) -> list[tuple[str, str]]:
        """Wait until every member is alive; returns those still missing at the timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [m for m in members if not self.has(*m)]
            if not missing or stop.is_set() or time.monotonic() > deadline:
                return missing
            time.sleep(0.02)

    def close(self) -> None:
        self._sub.undeclare()
