"""Stats records and liveliness: every service announces itself and publishes ~1 Hz.

A stats record is a flat JSON object whose keys are namespaced by role
(``replay/size``, ``learner/updates_per_s``; the glossary is docs/stats.md), plus ``role``,
``id`` and ``time_s``.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

import zenoh

from fusion.keys import Keys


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


def resident_memory_bytes() -> int:
    """Resident set size of this process, from /proc (Linux)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0
