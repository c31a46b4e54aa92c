"""What the robot side's processes share on zenoh: how they publish (who is alive:
:class:`fusionrl.core.stats.Members`).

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

__all__ = ["declare_publisher", "wait_matching"]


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
