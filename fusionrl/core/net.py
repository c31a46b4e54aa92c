"""Loopback ports: a free one, whether one is taken, whether something listens on it, waiting
until something does.

Used where a process starts a router on this machine and waits for it: `fusion train`'s
supervisor (fusionrl/app/children.py), `fusion robot` (fusionrl/robot/launch.py) and the tests.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

__all__ = ["free_port", "listening", "port_busy", "wait_port"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing holds now (the kernel's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_busy(port: int) -> bool:
    """Whether ``port`` on 127.0.0.1 cannot be bound (someone holds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def listening(port: int) -> bool:
    """Whether something accepts connections on 127.0.0.1:``port`` now."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_port(
    port: int,
    timeout_s: float = 15.0,
    *,
    alive: Callable[[], bool] = lambda: True,
    every_s: float = 0.05,
) -> None:
    """Return once something listens on 127.0.0.1:``port``, polling every ``every_s``.

    TimeoutError after ``timeout_s``; ChildProcessError as soon as ``alive()`` is false (the
    process that was to listen has exited).
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if listening(port):
            return
        if not alive():
            raise ChildProcessError(f"the process exited before listening on 127.0.0.1:{port}")
        time.sleep(every_s)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")
