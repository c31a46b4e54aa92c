"""Process lifecycle: the one way a role's process turns SIGTERM / SIGINT into a clean stop."""

from __future__ import annotations

import signal
import threading

__all__ = ["stop_on_signals"]


def stop_on_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop``; the loop ends after its step and flushes what it holds.

    Only the main thread may install handlers; called from another thread (a test running a
    role in a thread) it does nothing and the caller's ``stop`` is the only way out.
    """
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
