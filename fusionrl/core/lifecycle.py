"""Process lifecycle: the one way a role's process turns SIGTERM / SIGINT into a clean stop, and
the one way a parent stops a child process (SIGTERM, then SIGKILL)."""

from __future__ import annotations

import signal
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["signals_stop", "stop_on_signals", "stop_process"]


def stop_on_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop``; the loop ends after its step and flushes what it holds.

    Only the main thread may install handlers; called from another thread (a test running a
    role in a thread) it does nothing and the caller's ``stop`` is the only way out.
    """
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())


@contextmanager
def signals_stop(stop: threading.Event) -> Iterator[None]:
    """:func:`stop_on_signals` for the ``with`` block only: the handlers before it come back
    after it (a command run inside another program, a test, leaves its Ctrl-C alone)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    stop_on_signals(stop)
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout_s``; always reaps the process."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
