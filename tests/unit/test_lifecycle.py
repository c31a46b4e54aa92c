"""fusionrl.core.lifecycle: SIGINT and SIGTERM set a stop event, for a with block or for good."""

from __future__ import annotations

import os
import signal
import threading

from fusionrl.core.lifecycle import signals_stop


def test_a_signal_in_the_block_sets_stop_and_the_handlers_before_come_back() -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    stop = threading.Event()
    with signals_stop(stop):
        os.kill(os.getpid(), signal.SIGINT)  # delivered before kill returns, to this thread
        assert stop.wait(2.0)
        assert signal.getsignal(signal.SIGTERM) is not before[signal.SIGTERM]
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_outside_the_main_thread_it_installs_nothing() -> None:
    before = signal.getsignal(signal.SIGINT)
    seen: list[object] = []

    def body() -> None:
        with signals_stop(threading.Event()):
            seen.append(signal.getsignal(signal.SIGINT))

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [before]
