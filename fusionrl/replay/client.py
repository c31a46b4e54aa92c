"""What actors and the learner import: :class:`Inserter`, :class:`BatchFetcher`,
:class:`PrioritySender` and :func:`info`.

Neither side grows without bound when the other is slow or gone: the inserter's queue holds at
most ``queue_size`` messages and then pushes back (:class:`BackPressureTimeout`), and it keeps
at most ``unacked_messages`` put but not yet acknowledged; the batch fetcher keeps at most
``prefetch`` fetches of ``batches_per_fetch`` batches, queued or in flight.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import json
import queue
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from fusionrl.core.config import LearnerConfig
from fusionrl.core.keys import Keys
from fusionrl.core.wire import (
    KIND_EXPERIENCE,
    KIND_SAMPLE,
    Priorities,
    Transitions,
    WireError,
    decode,
    decode_ack,
    encode,
    encode_priorities,
)
from fusionrl.replay.ack_window import AckWindow

_BATCH_SIZE: int = LearnerConfig.model_fields["batch_size"].default


class BackPressureTimeout(TimeoutError):
    """The insert queue stayed full for ``put_timeout_s``: the replay is slow or gone."""


class SampleTimeout(TimeoutError):
    """No batch arrived within the timeout; the message carries the replay's last answer."""


class InfoTimeout(TimeoutError):
    """No replay answered ``replay/info`` in time."""


# How often the publishing thread looks at its unacknowledged messages while idle.
_TICK_S = 0.05


class Inserter:
    """Publishes experience batches on ``experience/<actor_id>`` from a background thread and
    keeps each one until the replay acknowledges it.

    ``insert`` encodes at once (the caller may reuse its arrays) and queues the message; a thread
    puts it with CongestionControl.BLOCK and reliable delivery (docs/architecture.md, "Delivery": a
    slow replay pushes back instead of losing data). Messages carry per-sender sequence numbers from
    0 and a random ``epoch`` chosen here, once per inserter, so the replay counts lost batches and
    tells a restart by the new epoch.

    Acknowledged inserts (docs/replay.md): the replay answers on ``replay/ack/<actor_id>`` once a
    message is in its log (fusionrl/replay/acks.py). Until then the message stays in an
    :class:`~fusionrl.replay.ack_window.AckWindow` of at most ``unacked_messages``, which decides
    when it is put again (after a later message's ack, after a silence of ``ack_timeout_s`` with
    backoff, and when a replay subscribes again); this class does the puts. A resend of a message
    the replay already holds is a duplicate to its sequence window: acknowledged as held, not stored
    twice.

    A full buffer is a window, not a ring: the thread waits for acks (``waits_for_acks``), the
    queue fills and :meth:`insert` pushes back. zenoh's BLOCK alone does not bound what is in
    flight: its queues and the router's took 220 messages of 100 KB while the replay had stored
    74 (measured on loopback), so a buffer that gave up its oldest would lose most of a burst.
    What can still be lost is counted here: a message the replay refuses for good
    (``refused_*``), what is still unacknowledged or queued at :meth:`close`
    (``abandoned_unacked_messages``), and at a kill what the last stats record showed as
    ``unacked_messages`` and ``queue_messages``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        actor_id: str,
        queue_size: int = 64,
        put_timeout_s: float = 10.0,
        unacked_messages: int = 64,
        ack_timeout_s: float = 5.0,
    ) -> None:
        if queue_size < 1 or unacked_messages < 1:
            raise ValueError(
                f"queue_size={queue_size} and unacked_messages={unacked_messages} must be >= 1"
            )
        self._window = AckWindow(
            limit=unacked_messages, ack_timeout_s=ack_timeout_s, now_s=time.monotonic()
        )
        self.actor_id = actor_id
        self.put_timeout_s = put_timeout_s
        self.unacked_limit = unacked_messages
        self.ack_timeout_s = ack_timeout_s
        self._publisher = session.declare_publisher(
            keys.experience(actor_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._queue: queue.Queue[tuple[int, bytes, int] | None] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        # Guards _pending, _window and the ack counters (the ack callback runs on zenoh's thread).
        self._idle = threading.Condition()
        self._pending = 0
        self._seq = 0
        # This process's epoch: a restart shows as a new epoch, not as seq 0
        # (fusionrl/replay/sequence.py)
        self.epoch = secrets.randbits(64) or 1
        self._closed = False
        self._counts = {
            "published_messages": 0,
            "published_transitions": 0,
            "put_errors": 0,
            "back_pressure_timeouts": 0,
            "waits_for_subscriber": 0,
            "resent_messages": 0,
            "waits_for_acks": 0,
            "abandoned_unacked_messages": 0,
            "bad_acks": 0,
            "stray_acks": 0,
        }
        self._closing = threading.Event()
        self._acks = session.declare_subscriber(keys.replay_ack(actor_id), self._on_ack)
        self._thread = threading.Thread(target=self._run, name=f"inserter-{actor_id}", daemon=True)
        self._thread.start()

    def insert(self, t: Transitions) -> None:
        """Queue ``t``; blocks while the queue is full, at most ``put_timeout_s``."""
        if self._closed:
            raise RuntimeError("Inserter is closed")
        if len(t) == 0:
            return
        with self._lock:
            seq = self._seq
            payload = encode(
                t, kind=KIND_EXPERIENCE, sender=self.actor_id, seq=seq, epoch=self.epoch
            )
            with self._idle:
                self._pending += 1
            try:
                self._queue.put((seq, payload, len(t)), timeout=self.put_timeout_s)
            except queue.Full:
                with self._idle:
                    self._pending -= 1
                self._counts["back_pressure_timeouts"] += 1
                raise BackPressureTimeout(
                    f"insert queue of {self._queue.maxsize} messages full for "
                    f"{self.put_timeout_s} s: is the replay running?"
                ) from None
            self._seq += 1

    def _run(self) -> None:
        while not self._closing.is_set():
            try:
                item = self._queue.get(timeout=_TICK_S)
            except queue.Empty:
                self._resend_due()
                continue
            if item is None:
                return
            seq, payload, n = item
            try:
                self._wait_for_subscriber()
                self._resend_due()  # after a replay restart: what it may have lost goes first
                self._wait_for_room()
                self._remember(seq, payload, n)  # before the put: the ack may be quicker
                self._publisher.put(payload)
                self._counts["published_messages"] += 1
                self._counts["published_transitions"] += n
            except zenoh.ZError:
                self._counts["put_errors"] += 1  # kept unacknowledged: resent on the timeout
            finally:
                with self._idle:
                    self._pending -= 1
                    self._idle.notify_all()

    def _wait_for_room(self) -> None:
        """While ``unacked_messages`` wait for their acks, wait too (resending what is due)."""
        waited = False
        while True:
            with self._idle:
                if self._window.has_room() or self._closing.is_set():
                    return
                if not waited:
                    self._counts["waits_for_acks"] += 1
                    waited = True
                self._idle.wait(_TICK_S)
            self._resend_due()

    def _remember(self, seq: int, payload: bytes, n: int) -> None:
        """Keep the message until acknowledged."""
        with self._idle:
            self._window.put(seq, payload, n, now_s=time.monotonic())

    def _resend_due(self) -> None:
        """Put again what the window says is due."""
        # zenoh's stubs type matching_status as bool; it is a MatchingStatus
        matched = bool(self._publisher.matching_status.matching)  # type: ignore[attr-defined]
        with self._idle:
            due = self._window.due(now_s=time.monotonic(), matched=matched)
        for seq in due:
            if self._closing.is_set():
                return
            with self._idle:
                payload = self._window.resend(seq, now_s=time.monotonic())
            if payload is None:
                continue  # acknowledged meanwhile
            try:
                self._publisher.put(payload)
            except zenoh.ZError:
                self._counts["put_errors"] += 1
                continue
            self._counts["resent_messages"] += 1

    def _on_ack(self, sample: zenoh.Sample) -> None:
        """zenoh's callback: hand the acks of this process's epoch to the window."""
        try:
            header, acks = decode_ack(sample.payload.to_bytes())
        except WireError:
            with self._idle:
                self._counts["bad_acks"] += 1
            return
        with self._idle:
            if header.epoch != self.epoch:  # for an earlier process of this actor id
                self._counts["stray_acks"] += 1
                return
            self._window.ack(acks.seq.tolist(), acks.status.tolist(), now_s=time.monotonic())
            self._idle.notify_all()

    def _wait_for_subscriber(self) -> None:
        """Hold the message until a replay subscribes (or the inserter closes).

        zenoh drops a put that no subscriber matches, even with BLOCK and reliable delivery; a
        fresh session may not have heard the replay's subscription yet (seen under load), and a
        replay may be restarting. Waiting here keeps the message: the queue fills and
        :meth:`insert` pushes back with :class:`BackPressureTimeout` if the replay stays away.
        """
        waited = False
        # zenoh's stubs type matching_status as bool; it is a MatchingStatus
        while not self._publisher.matching_status.matching:  # type: ignore[attr-defined]
            with self._idle:
                self._window.subscriber_gone()
            if self._closing.is_set():
                return
            if not waited:
                self._counts["waits_for_subscriber"] += 1
                waited = True
            time.sleep(0.005)

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait until every queued message is put and acknowledged; False if ``timeout_s`` ran
        out first."""
        with self._idle:
            return self._idle.wait_for(
                lambda: self._pending == 0 and not self._window, timeout=timeout_s
            )

    def stats(self) -> dict[str, int]:
        with self._idle:
            unacked = len(self._window)
            unacked_n = self._window.transitions
            counts = {**self._counts, **self._window.counts}
        return {
            **counts,
            "queue_messages": self._queue.qsize(),
            "unacked_messages": unacked,
            "unacked_transitions": unacked_n,
            "next_seq": self._seq,
        }

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush up to ``timeout_s`` (acknowledgements included), stop the thread, undeclare the
        publisher and the ack subscriber. What is still unacknowledged then is counted as
        ``abandoned_unacked_messages``."""
        if self._closed:
            return
        self._closed = True
        self.flush(timeout_s)
        self._closing.set()  # a thread still waiting for a subscriber gives up
        with contextlib.suppress(queue.Full):  # the thread is stuck in put(): it is a daemon
            self._queue.put(None, timeout=timeout_s)
        self._thread.join(timeout=timeout_s)
        self._acks.undeclare()
        self._publisher.undeclare()
        never_put = 0
        with contextlib.suppress(queue.Empty):
            while True:
                never_put += self._queue.get_nowait() is not None
        with self._idle:
            self._counts["abandoned_unacked_messages"] = len(self._window) + never_put

    def __enter__(self) -> Inserter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class _Fetch:
    got: bool = False
    error: str | None = None
    batches: list[Transitions] = field(default_factory=list)


class BatchFetcher:
    """Prefetches sampled batches from ``replay/sample`` into a bounded buffer (the network
    side; which transitions a batch holds is the replay's choice, fusionrl/replay/sampling.py).

    Up to ``prefetch`` queries are in flight or waiting to be consumed, each asking for
    ``batches_per_fetch`` batches of ``batch_size`` (one reply message). A fetch slot is freed
    when its last batch is taken, so memory stays at most ``prefetch * batches_per_fetch``
    batches however slow the learner is.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        batch_size: int = _BATCH_SIZE,
        batches_per_fetch: int = 16,
        prefetch: int = 4,
        timeout_s: float = 5.0,
    ) -> None:
        for name, v in (
            ("batch_size", batch_size),
            ("batches_per_fetch", batches_per_fetch),
            ("prefetch", prefetch),
        ):
            if v < 1:
                raise ValueError(f"{name}={v} must be >= 1")
        self.batch_size = batch_size
        self.batches_per_fetch = batches_per_fetch
        self.timeout_s = timeout_s
        self._session = session
        self._selector = (
            f"{keys.replay_sample}?batch_size={batch_size};num_batches={batches_per_fetch};"
            f"timeout_ms={max(1, round(timeout_s * 1000))}"  # the replay draws nothing for us later
        )
        self._slots = threading.Semaphore(prefetch)
        self._ready: collections.deque[tuple[Transitions, bool]] = collections.deque()
        self._cond = threading.Condition()
        self._closed = threading.Event()
        self._failures = 0
        self.last_error: str | None = None
        self.fetched_batches = 0
        self._thread = threading.Thread(target=self._run, name="batch-fetch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._closed.is_set():
            if not self._slots.acquire(timeout=0.1):
                continue
            if self._failures:  # the replay is absent or refused: do not spin
                self._closed.wait(min(0.5, 0.01 * 2 ** min(self._failures, 6)))
            state = _Fetch()
            try:
                self._session.get(
                    self._selector,
                    zenoh.handlers.Callback(
                        functools.partial(self._on_reply, state),
                        functools.partial(self._on_done, state),
                    ),
                    consolidation=zenoh.ConsolidationMode.NONE,
                    timeout=self.timeout_s,
                )
            except zenoh.ZError as exc:
                self.last_error = f"get failed: {exc}"
                self._failures += 1
                self._slots.release()

    def _on_reply(self, state: _Fetch, reply: zenoh.Reply) -> None:
        if reply.ok is None:
            state.error = reply.err.payload.to_string() if reply.err is not None else "error"
            return
        try:
            # bytearray: the decoded arrays are writable views (torch.from_numpy wants that).
            _, t = decode(bytearray(reply.ok.payload.to_bytes()), expect_kind=KIND_SAMPLE)
        except WireError as exc:
            state.error = f"bad sample reply: {exc}"
            return
        bs = self.batch_size
        n = len(t) // bs
        if n < 1 or len(t) % bs:
            state.error = f"reply of {len(t)} transitions is not a multiple of batch_size {bs}"
            return
        state.batches = [t.select(slice(i * bs, (i + 1) * bs)) for i in range(n)]
        state.got = True

    def _on_done(self, state: _Fetch) -> None:
        if not state.got:
            self.last_error = state.error or f"no reply from the replay within {self.timeout_s} s"
            self._failures += 1
            self._slots.release()
            return
        self._failures = 0
        with self._cond:
            last = len(state.batches) - 1
            self._ready.extend((b, i == last) for i, b in enumerate(state.batches))
            self.fetched_batches += len(state.batches)
            self._cond.notify()

    def sample(self, timeout_s: float | None = None) -> Transitions:
        """One batch of ``batch_size``; raises :class:`SampleTimeout` after ``timeout_s``."""
        wait_s = self.timeout_s if timeout_s is None else timeout_s
        with self._cond:
            if not self._cond.wait_for(lambda: bool(self._ready), timeout=wait_s):
                raise SampleTimeout(
                    f"no sampled batch within {wait_s} s; replay's last answer: {self.last_error}"
                )
            batch, last_of_fetch = self._ready.popleft()
        if last_of_fetch:
            self._slots.release()
        return batch

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=1.0)

    def __enter__(self) -> BatchFetcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PrioritySender:
    """Sends new |TD| of sampled transitions to a prioritized replay on ``replay/priorities``.

    Put with congestion control DROP: the learner is the bottleneck and must never wait on the
    replay. A message lost on the way leaves those transitions at their old priority until they
    are drawn again; the replay counts the gaps in ``seq`` (``replay/priority_messages_lost``).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, *, sender: str) -> None:
        self.sender = sender
        self._publisher = session.declare_publisher(
            keys.replay_priorities, congestion_control=zenoh.CongestionControl.DROP
        )
        self.sent_messages = 0
        self.put_errors = 0

    def send(
        self, index: np.ndarray, td_abs: np.ndarray, *, learner_step: int, total_updates: int
    ) -> None:
        """One message: the ``index`` of each sampled transition (as the reply named it), its
        new ``td_abs``, and the learner's progress (the replay anneals beta on it)."""
        payload = encode_priorities(
            Priorities(index, td_abs, learner_step, total_updates),
            sender=self.sender,
            seq=self.sent_messages,
        )
        try:
            self._publisher.put(payload)
        except zenoh.ZError:
            self.put_errors += 1
            return
        self.sent_messages += 1

    def close(self) -> None:
        self._publisher.undeclare()


def info(session: zenoh.Session, keys: Keys, *, timeout_s: float = 2.0) -> dict[str, Any]:
    """The replay's ``replay/info`` JSON; raises :class:`InfoTimeout` when nobody answers."""
    t0 = time.monotonic()
    for reply in session.get(keys.replay_info, timeout=timeout_s):
        if reply.ok is not None:
            record: dict[str, Any] = json.loads(reply.ok.payload.to_string())
            return record
    raise InfoTimeout(f"no replay answered {keys.replay_info} in {time.monotonic() - t0:.1f} s")
