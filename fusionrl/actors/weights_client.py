"""The actor's side of "weights on the wire": newest weights without ever stalling the loop.

Modelled on Acme's ``VariableClient``: the acting loop never waits for the network. A zenoh
subscriber on ``weights`` (the learner publishes there with congestion control DROP, so a
version can be missed) and a background poll of ``weights/latest`` (which catches up on missed
versions and serves late joiners) both hand their bytes to :meth:`WeightsClient.offer`; it
decodes them off the loop's thread and keeps only the newest version. Between two env steps the
loop calls :meth:`WeightsClient.take`, which returns that newest decoded weights at most once.

``policy_lag`` is the newest version the client has *seen* minus the version the loop is acting
with; a lag that stays above 0 means the loop is not picking weights up (or the actor is
following a fixed file).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from fusionrl.core.keys import Keys

__all__ = ["WeightsClient", "query_latest"]

log = logging.getLogger(__name__)


def query_latest(session: Any, keys: Keys, *, timeout_s: float) -> bytes | None:
    """One ``get`` on ``weights/latest``: the learner's newest bytes, or None (no learner yet)."""
    replies = session.get(keys.weights_latest, timeout=timeout_s)
    data: bytes | None = None
    for reply in replies:
        if reply.ok is not None:
            data = reply.ok.payload.to_bytes()
    return data


class WeightsClient:
    """Subscribes to ``weights``, polls ``weights/latest``; the loop takes the newest version.

    ``decode`` turns bytes into an object with ``version`` and ``learner_step`` attributes
    (``fusionrl.models.weights.from_bytes`` bound to the expected architecture); it runs on zenoh's
    or the poll thread, never on the acting loop. Bytes that fail to decode are counted and
    dropped, never acted on.
    """

    def __init__(
        self,
        session: Any,
        keys: Keys,
        *,
        decode: Any,
        poll_period_s: float = 5.0,
        query_timeout_s: float = 2.0,
    ) -> None:
        self._session = session
        self._keys = keys
        self._decode = decode
        self._poll_period_s = poll_period_s
        self._query_timeout_s = query_timeout_s
        self._lock = threading.Lock()
        self._newest: Any = None  # newest decoded weights seen
        self._taken_version = 0  # version of the newest weights handed to the loop
        self._arrived = threading.Event()
        self._fresh = threading.Event()  # set while a version newer than the taken one waits
        self._stop = threading.Event()
        self.received = 0
        self.rejected = 0
        self.newest_source = "none"
        self._subscriber = session.declare_subscriber(keys.weights, self._on_sample)
        self._poller = threading.Thread(target=self._poll_loop, name="weights-poll", daemon=True)
        self._poller.start()

    # ---- producers (zenoh callback thread, poll thread) --------------------------------------
    def _on_sample(self, sample: Any) -> None:
        self.offer(sample.payload.to_bytes(), source="broadcast")

    def offer(self, data: bytes, *, source: str = "broadcast") -> bool:
        """Decode ``data`` and keep it if it is newer than what we have. True when kept.

        ``source`` (``broadcast`` or ``latest``) is remembered with it, for the stats.
        """
        try:
            loaded = self._decode(data)
        except Exception as exc:  # a bad peer or a mismatched architecture: never act on it
            self.rejected += 1
            log.warning("rejected weights (%d bytes): %s", len(data), exc)
            return False
        with self._lock:
            self.received += 1
            if self._newest is not None and loaded.version <= self._newest.version:
                return False
            self._newest = loaded
            self.newest_source = source
            self._fresh.set()
        self._arrived.set()
        return True

    def _poll_loop(self) -> None:
        while not self._stop.wait(self._poll_period_s):
            self.poll_once()

    def poll_once(self) -> bool:
        """Query ``weights/latest`` once (blocking up to the query timeout)."""
        try:
            data = query_latest(self._session, self._keys, timeout_s=self._query_timeout_s)
        except Exception as exc:  # the session is closing, or the router is away
            log.debug("weights/latest query failed: %s", exc)
            return False
        return data is not None and self.offer(data, source="latest")

    # ---- the acting loop ---------------------------------------------------------------------
    def wait_first(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Before acting: wait up to ``timeout_s`` for any weights. True when some arrived."""
        deadline = time.monotonic() + timeout_s
        while not self._arrived.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0 or (stop is not None and stop.is_set()):
                break
            # A get with no learner returns at once; pace the retries.
            if not self.poll_once():
                self._arrived.wait(min(0.25, max(remaining, 0.0)))
        return self._arrived.is_set()

    def take(self) -> tuple[Any, str] | None:
        """(newest weights, their source) if newer than the last taken, else None.

        Never blocks on I/O: decoding already happened on the producing thread.
        """
        with self._lock:
            newest = self._newest
            self._fresh.clear()
            if newest is None or newest.version <= self._taken_version:
                return None
            self._taken_version = newest.version
            return newest, self.newest_source

    def wait_fresh(self, timeout_s: float) -> bool:
        """Sleep until weights newer than the last taken arrive, at most ``timeout_s``: a paced
        actor waits here for the learner without waking up to poll (40 actors polling every
        10 ms took the learner's cores). True when some are waiting to be taken."""
        return self._fresh.wait(max(0.0, timeout_s))

    @property
    def newest_version(self) -> int:
        with self._lock:
            return 0 if self._newest is None else int(self._newest.version)

    @property
    def newest_learner_step(self) -> int:
        with self._lock:
            return 0 if self._newest is None else int(self._newest.learner_step)

    def policy_lag(self, acting_version: int) -> int:
        """Learner versions the loop is behind: newest seen minus the one it acts with."""
        return max(0, self.newest_version - acting_version)

    def close(self) -> None:
        self._stop.set()
        self._poller.join(timeout=self._query_timeout_s + 1.0)
        try:
            self._subscriber.undeclare()
        except Exception as exc:  # the session may already be closed
            log.debug("undeclare weights subscriber: %s", exc)
