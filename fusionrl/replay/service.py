"""`fusion replay`: the shared FIFO experience pool of the paper (Sec. IV-C, V) over zenoh.

Threads, and why:

* zenoh's subscriber callback only copies each experience payload into a bounded queue
  (docs/architecture.md, "Callbacks and queries": a busy callback stalls the session). When
  the queue is full the callback waits, the session stops reading, and actors publishing with
  BLOCK feel the back-pressure: no loss.
* the main loop (:func:`serve`) drains that queue: decode + validate, then insert; it also
  publishes stats ~1 Hz and takes snapshots.
* the ``replay/sample`` callback hands each query to a sample worker thread through a bounded
  queue (a full queue answers ``busy`` at once), because a query may wait for the min-size gate
  or the rate limiter up to ``sample_wait_s``, and a session runs a queryable's callbacks one
  at a time. Each query gets exactly one reply: one ``KIND_SAMPLE`` message holding
  ``batch_size * num_batches`` transitions (the client splits it), or an error
  ``"<reason>: <detail>"`` with reason ``not_ready``, ``rate_limited``, ``bad_parameters``,
  ``busy`` or ``expired``. A query names its own timeout (``timeout_ms``, as the learner's
  fetcher does); one that waited here behind others until no answer could reach the asker in
  time is answered ``expired`` and nothing is drawn for it (:func:`wait_budget`).
* after each round of ingest the main loop acknowledges what it took, one ``KIND_ACK``
  message per actor process on ``replay/ack/<actor_id>`` (fusionrl/replay/acks.py; put with DROP: a
  lost ack costs a resend, which the sequence window answers as already held), so that an actor
  keeps every batch until the replay holds it and resends what a crash or an outage lost.
* ``replay/info`` is answered in its callback (a JSON dict, the same keys as the stats record).
* with ``sampling = "prioritized"`` only: the ``replay/priorities`` subscriber copies each
  learner message into a bounded queue without waiting (a full queue drops it, counted: the
  learner must never be slowed by the replay), and the main loop applies them between ingests.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from fusionrl.core.config import LearnerConfig, ReplayConfig, Settings
from fusionrl.core.keys import Keys
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.session import open_session
from fusionrl.core.stats import Announcer, resident_memory_bytes
from fusionrl.core.wire import (
    KIND_EXPERIENCE,
    KIND_SAMPLE,
    WireError,
    decode,
    decode_priorities,
    encode,
    encode_ack,
)
from fusionrl.replay.acks import AckBook, ack_status
from fusionrl.replay.log import IngestLog
from fusionrl.replay.plausible import Plausibility
from fusionrl.replay.sampling import Admission
from fusionrl.replay.snapshot import complete_snapshots, restore_latest, write_snapshot
from fusionrl.replay.table import Table

# A sample query without batch_size draws the learner's default minibatch.
_BATCH_SIZE: int = LearnerConfig.model_fields["batch_size"].default

# Priority messages held before they are applied (each is ~6 KB: 8 updates x 32 draws).
PRIORITY_QUEUE_MESSAGES = 64


class _Rates:
    """Per-second rates between two stats records."""

    def __init__(self) -> None:
        self.t = time.monotonic()
        self.inserted = 0
        self.sampled = 0
        self.inserts_per_s = 0.0
        self.samples_per_s = 0.0

    def advance(self, inserted: int, sampled: int) -> None:
        now = time.monotonic()
        dt = max(now - self.t, 1e-6)
        self.inserts_per_s = (inserted - self.inserted) / dt
        self.samples_per_s = (sampled - self.sampled) / dt
        self.t, self.inserted, self.sampled = now, inserted, sampled


@dataclass(eq=False)
class ServiceState:
    """What the replay's main loop works on, handed to its helpers as one value: the table and
    what feeds it, and what the service notes about itself for its stats record (the table's
    own counters are in ``table.counters``). Only the main loop writes it, except
    ``priority_messages_dropped`` (the priorities callback) and the queues."""

    table: Table
    plausible: Plausibility
    log: IngestLog | None = None
    acks: AckBook = field(default_factory=AckBook)
    rates: _Rates = field(default_factory=_Rates)
    # experience payloads from the subscriber, (key, payload); sized by ingest_queue_messages
    inbox: queue.Queue[tuple[str, bytes]] = field(init=False)
    # priorities messages from the learner (prioritized sampling only)
    updates: queue.Queue[bytes] = field(
        default_factory=lambda: queue.Queue(maxsize=PRIORITY_QUEUE_MESSAGES)
    )
    restore_s: float | None = None  # how long the restore of the newest snapshot took
    restored_from: str | None = None  # that snapshot's folder
    restored_transitions: int | None = None  # held at start: the snapshot and the log after it
    snapshot_s: float | None = None  # how long the last snapshot write took
    snapshot_unix_s: float | None = None  # when the newest snapshot (written or restored) was
    log_replay_s: float | None = None  # how long the log's replay at start took
    log_write_errors: int = 0  # log appends that failed: stored in memory only
    priority_messages_dropped: int = 0  # priorities messages that found the queue full

    def __post_init__(self) -> None:
        self.inbox = queue.Queue(maxsize=self.cfg.ingest_queue_messages)

    @property
    def cfg(self) -> ReplayConfig:
        return self.table.cfg


def open_state(cfg: ReplayConfig, plausible: Plausibility) -> ServiceState:
    """The state at start: a fresh table, or with ``snapshot_dir`` the newest complete snapshot
    and (with ``log``) the log since it replayed, and a new log segment begun."""
    state = ServiceState(Table(cfg), plausible)
    if cfg.snapshot_dir:
        _restore(state)
        if cfg.log:
            state.log = IngestLog(cfg.snapshot_dir, fsync_period_s=cfg.log_fsync_period_s)
            _replay_log(state)
            state.log.start_segment(state.table.storage.tail)
        state.restored_transitions = state.table.storage.size
    return state


def serve(settings: Settings, *, stop: threading.Event | None = None) -> None:
    """Run the replay service until ``stop`` is set or SIGTERM/SIGINT; snapshot on the way out."""
    cfg = settings.replay
    keys = Keys(settings.zenoh.run)
    stop = stop or threading.Event()
    stop_on_signals(stop)

    malloc = _Malloc()
    plausible = Plausibility(
        reward_min_per_step=cfg.reward_min_per_step,
        reward_max_per_step=cfg.reward_max_per_step,
        max_episode_steps=settings.arena.max_episode_steps,
    )
    state = open_state(cfg, plausible)
    table, log = state.table, state.log
    last_snapshot = time.monotonic()
    last_snapshot_tail = table.storage.tail
    queries: queue.Queue[tuple[zenoh.Query, float]] = queue.Queue(maxsize=64)

    with open_session(settings.zenoh) as session:
        subscriber = session.declare_subscriber(
            keys.experience_all,
            lambda s: _enqueue(state.inbox, (str(s.key_expr), s.payload.to_bytes()), stop),
        )
        sampleable = session.declare_queryable(
            keys.replay_sample, lambda q: _accept_query(queries, q, table)
        )
        infoable = session.declare_queryable(
            keys.replay_info, lambda q: _answer_info(q, keys, _record(state))
        )
        prioritized = None
        if table.priorities is not None:
            prioritized = session.declare_subscriber(
                keys.replay_priorities, lambda s: _offer(state, s.payload.to_bytes())
            )
        worker = threading.Thread(
            target=_sample_worker,
            args=(table, cfg, keys, queries, stop),
            name="replay-sample",
            daemon=True,
        )
        worker.start()
        announcer = Announcer(session, keys, role="replay", ident=cfg.ident)
        print(
            f"replay {cfg.ident}: run {keys.run}, capacity {cfg.capacity}, "
            f"size {table.storage.size}, min_size_to_sample {cfg.min_size_to_sample}, "
            f"sampling {cfg.sampling}",
            flush=True,
        )
        try:
            while not stop.is_set():
                _drain(state, timeout_s=0.05)
                _send_acks(session, keys, state.acks, sender=cfg.ident)
                if log is not None:
                    log.sync_if_due()
                _apply_priorities(state.updates, table)
                if announcer.due(cfg.stats_period_s):
                    malloc.trim()
                    announcer.publish(_record(state, advance=True))
                due = time.monotonic() - last_snapshot >= cfg.snapshot_period_s
                if cfg.snapshot_dir and due and table.storage.tail != last_snapshot_tail:
                    _snapshot(state)
                    last_snapshot, last_snapshot_tail = time.monotonic(), table.storage.tail
        finally:
            stop.set()
            subscriber.undeclare()
            if prioritized is not None:
                prioritized.undeclare()
            while _drain(state, timeout_s=0.0):
                pass  # what was received is kept
            _send_acks(session, keys, state.acks, sender=cfg.ident)
            if cfg.snapshot_dir and table.storage.tail != last_snapshot_tail:
                _snapshot(state)
            if log is not None:
                log.close()
            worker.join(timeout=cfg.sample_wait_s + 1.0)
            sampleable.undeclare()
            infoable.undeclare()
            announcer.close()


class _Malloc:
    """glibc knobs that keep payload copies from inflating resident memory (Linux only).

    Every experience payload (~400 KB) is copied by the subscriber thread and freed by the main
    loop; glibc serves these from per-thread arenas (64 MB heaps) and keeps the freed space.
    Measured here at 300k transitions: 424 MB resident without, 309 MB with a fixed mmap
    threshold plus ``malloc_trim`` once per stats period (about 0.1 KB per transition at 1M).
    """

    def __init__(self) -> None:
        self._libc: Any = None
        name = ctypes.util.find_library("c") if sys.platform.startswith("linux") else None
        if not name:
            return
        try:
            libc = ctypes.CDLL(name)
            libc.mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD; fixing it stops the dynamic rule
            self._libc = libc
        except (OSError, AttributeError):
            self._libc = None

    def trim(self) -> None:
        if self._libc is not None:
            self._libc.malloc_trim(0)


# ---- ingest ------------------------------------------------------------------------------
def _enqueue(
    inbox: queue.Queue[tuple[str, bytes]], item: tuple[str, bytes], stop: threading.Event
) -> None:
    """Subscriber callback: wait for room (back-pressure), but never past shutdown."""
    while not stop.is_set():
        try:
            inbox.put(item, timeout=0.2)
            return
        except queue.Full:
            continue


def _drain(state: ServiceState, *, timeout_s: float) -> int:
    """Decode, validate and insert queued messages (waiting ``timeout_s`` for the first).

    At most one queue's worth per call: under steady back-pressure the queue never empties,
    and the loop must still get back to its stats and snapshots.
    """
    inbox = state.inbox
    try:
        item = inbox.get(timeout=timeout_s) if timeout_s > 0 else inbox.get_nowait()
    except queue.Empty:
        return 0
    done = 0
    while True:
        _ingest(state, *item)
        done += 1
        if done >= inbox.maxsize:
            return done
        try:
            item = inbox.get_nowait()
        except queue.Empty:
            return done


def _ingest(state: ServiceState, key: str, payload: bytes) -> None:
    """Validate one experience message, store it if the sequence window admits it, and note
    its ack (fusionrl/replay/acks.py): only after the log holds it is it acknowledged as logged."""
    table, log = state.table, state.log
    try:
        header, batch = decode(payload, expect_kind=KIND_EXPERIENCE)
        state.plausible.check(
            batch
        )  # the schema holds; now the task's numbers (fusionrl/replay/plausible.py)
    except WireError as exc:
        table.reject(exc.reason)
        return
    if key.rsplit("/", 1)[-1] != header.sender:
        table.reject("sender_mismatch")  # experience/<actor_id> must match the header's sender
        return
    logged = False

    def journal() -> None:  # accepted: into the log before the table (fusionrl/replay/log.py)
        nonlocal logged
        if log is None:
            return
        try:
            log.append(payload)
            logged = True
        except OSError as exc:  # a full disk must not end the service: stored, not durable
            state.log_write_errors += 1
            print(f"replay: log append failed: {exc}", file=sys.stderr, flush=True)

    verdict = table.insert(header, batch, journal=journal)
    status = ack_status(verdict, logged=logged)
    state.acks.add(header.sender, header.epoch, header.seq, status, transitions=len(batch))


def _send_acks(session: zenoh.Session, keys: Keys, acks: AckBook, *, sender: str) -> None:
    """Put the acks of the last round, one message per actor process, with DROP: the replay
    never waits on an actor, and a lost ack only costs the actor a resend."""
    for actor_id, epoch, body in acks.take():
        try:
            session.put(
                keys.replay_ack(actor_id),
                encode_ack(body, sender=sender, seq=acks.messages_sent, epoch=epoch),
                congestion_control=zenoh.CongestionControl.DROP,
            )
            acks.messages_sent += 1
        except (zenoh.ZError, ValueError):  # ValueError: an id no key may carry
            acks.send_errors += 1


# ---- priorities (prioritized sampling) ----------------------------------------------------
def _offer(state: ServiceState, payload: bytes) -> None:
    """Subscriber callback: queue a priorities message, or drop it (counted) when full."""
    try:
        state.updates.put_nowait(payload)
    except queue.Full:
        state.priority_messages_dropped += 1


def _apply_priorities(updates: queue.Queue[bytes], table: Table) -> None:
    """Validate and apply every queued priorities message; a bad one is a counted reject."""
    while True:
        try:
            payload = updates.get_nowait()
        except queue.Empty:
            return
        try:
            header, priorities = decode_priorities(payload)
        except WireError as exc:
            table.reject(f"priorities_{exc.reason}")
            continue
        table.update_priorities(header, priorities)


# ---- sampling ----------------------------------------------------------------------------
# What a reply needs after the draw (encode, put, transit) out of the asker's own timeout.
REPLY_MARGIN_S = 0.25


def _accept_query(
    queries: queue.Queue[tuple[zenoh.Query, float]], query: zenoh.Query, table: Table
) -> None:
    try:
        queries.put_nowait((query, time.monotonic()))
    except queue.Full:
        table.refuse("busy")
        query.reply_err(b"busy: too many sample queries waiting")
        query.drop()


def _parse(query: zenoh.Query, cfg: ReplayConfig) -> tuple[int, int, float | None]:
    """(batch_size, num_batches, the asker's timeout in seconds or None) of a sample query."""
    params = query.parameters
    try:
        batch_size = int(params.get("batch_size", "") or _BATCH_SIZE)
        num_batches = int(params.get("num_batches", "1") or "1")
        timeout_ms = params.get("timeout_ms", "")
        timeout_s = int(timeout_ms) / 1000.0 if timeout_ms else None
    except ValueError as exc:
        raise ValueError(
            f"batch_size, num_batches and timeout_ms must be integers ({exc})"
        ) from exc
    if timeout_s is not None and timeout_s <= 0:
        raise ValueError(f"timeout_ms={timeout_ms} must be > 0")
    if not 1 <= batch_size <= cfg.max_batch_size:
        raise ValueError(f"batch_size={batch_size} outside 1..{cfg.max_batch_size}")
    if not 1 <= num_batches <= cfg.max_batches_per_query:
        raise ValueError(f"num_batches={num_batches} outside 1..{cfg.max_batches_per_query}")
    return batch_size, num_batches, timeout_s


def wait_budget(
    sample_wait_s: float, *, asker_timeout_s: float | None, queued_s: float
) -> float | None:
    """How long a sample query may wait for the gate and the limiter: ``sample_wait_s``, less
    what its answer would arrive after the asker stopped listening (its ``timeout_ms``, the
    ``queued_s`` it already waited here behind other queries, :data:`REPLY_MARGIN_S` for the
    reply). None: the asker will have given up before any answer reaches it, so nothing may be
    drawn for it (a draw it never receives still counts against the rate limiter, and enough
    of them stall the learner for good: its updates pace the actors that feed the limiter)."""
    if asker_timeout_s is None:
        return sample_wait_s
    left = asker_timeout_s - queued_s - REPLY_MARGIN_S
    if left <= 0.0:
        return None
    return min(sample_wait_s, left)


def _sample_worker(
    table: Table,
    cfg: ReplayConfig,
    keys: Keys,
    queries: queue.Queue[tuple[zenoh.Query, float]],
    stop: threading.Event,
) -> None:
    seq = 0
    while not stop.is_set() or not queries.empty():
        try:
            query, arrived = queries.get(timeout=0.1)
        except queue.Empty:
            continue
        try:
            try:
                batch_size, num_batches, asker_timeout_s = _parse(query, cfg)
            except ValueError as exc:
                table.refuse("bad_parameters")
                query.reply_err(f"bad_parameters: {exc}".encode())
                continue
            wait_s = wait_budget(
                0.0 if stop.is_set() else cfg.sample_wait_s,
                asker_timeout_s=asker_timeout_s,
                queued_s=time.monotonic() - arrived,
            )
            if wait_s is None:
                table.refuse("expired")
                query.reply_err(b"expired: the query waited past its timeout_ms here")
                continue
            got = table.sample(batch_size * num_batches, wait_s=wait_s, batch_size=batch_size)
            if isinstance(got, Admission):
                query.reply_err(f"{got.reason}: {got.detail}".encode())
                continue
            query.reply(
                keys.replay_sample, encode(got, kind=KIND_SAMPLE, sender=cfg.ident, seq=seq)
            )
            seq += 1
        except Exception as exc:  # noqa: BLE001 - one bad query must not end the service
            print(f"replay: sample query failed: {exc!r}", file=sys.stderr, flush=True)
        finally:
            query.drop()


# ---- stats, info, snapshots ---------------------------------------------------------------
def _record(state: ServiceState, *, advance: bool = False) -> dict[str, Any]:
    """The stats record (and ``replay/info``'s answer); ``advance`` moves the rates on."""
    table, cfg, rates, log = state.table, state.cfg, state.rates, state.log
    with table.lock:
        c = table.counters
        if advance:
            rates.advance(c.inserted_transitions, c.sampled_transitions)
        s = table.storage
        written = state.snapshot_unix_s
        record = {
            "replay/size": s.size,
            "replay/capacity": s.capacity,
            "replay/min_size_to_sample": cfg.min_size_to_sample,
            "replay/inserts_per_s": rates.inserts_per_s,
            "replay/samples_per_s": rates.samples_per_s,
            "replay/inserted_transitions": c.inserted_transitions,
            "replay/inserted_messages": c.inserted_messages,
            "replay/sampled_transitions": c.sampled_transitions,
            "replay/sample_queries": c.sample_queries,
            "replay/refused_queries": dict(c.refused_queries),
            "replay/rejects": dict(c.rejects),
            "replay/lost_batches": {k: v.lost_batches for k, v in table.senders.items()},
            "replay/actor_restarts": {
                k: v.restarts for k, v in table.senders.items() if v.restarts
            },
            "replay/evicted_for_rows": s.evicted_for_rows,
            "replay/obs_rows_used": min(s.rows_allocated, s.obs_rows),
            "replay/table_bytes": s.nbytes,
            "replay/resident_bytes": resident_memory_bytes(),
            "replay/ingest_queue_messages": state.inbox.qsize(),
            "replay/snapshot_age_s": None if written is None else time.time() - written,
            "replay/snapshot_write_s": state.snapshot_s,
            "replay/restore_s": state.restore_s,
            "replay/restored_from": state.restored_from,
            "replay/restored_transitions": state.restored_transitions,
            "replay/sampling": cfg.sampling,
            "replay/log_fsync_period_s": None if log is None else log.fsync_period_s,
            "replay/log_appended_messages": 0 if log is None else log.appended_messages,
            "replay/log_unsynced_messages": 0 if log is None else log.unsynced_messages,
            "replay/log_replayed_messages": 0 if log is None else log.replayed_messages,
            "replay/log_torn_records": 0 if log is None else log.torn_records,
            "replay/log_write_errors": state.log_write_errors,
            "replay/log_replay_s": state.log_replay_s,
            **state.acks.stats(),
        }
        if table.priorities is not None:
            record.update({f"replay/{k}": v for k, v in table.priorities.stats(s.size).items()})
            record.update(
                {
                    "replay/priority_messages": c.priority_messages,
                    "replay/priority_messages_lost": c.priority_messages_lost,
                    "replay/priority_messages_dropped": state.priority_messages_dropped,
                    "replay/priority_updates_applied": c.priority_updates_applied,
                    "replay/priority_updates_stale": c.priority_updates_stale,
                }
            )
        return record


def _answer_info(query: zenoh.Query, keys: Keys, record: dict[str, Any]) -> None:
    try:
        query.reply(keys.replay_info, json.dumps(record))
    finally:
        query.drop()


def _restore(state: ServiceState) -> None:
    table, cfg = state.table, state.cfg
    if not cfg.snapshot_dir:
        return
    t0 = time.perf_counter()
    path, meta, problems = restore_latest(cfg.snapshot_dir, table.storage)
    for p in problems:
        print(f"replay: skipped snapshot: {p}", file=sys.stderr, flush=True)
    if path is None:
        return
    table.restored(meta.get("extra", {}))
    state.restore_s = time.perf_counter() - t0
    state.restored_from = str(path)
    state.snapshot_unix_s = meta.get("written_unix_s")
    print(
        f"replay: restored {table.storage.size} transitions from {path} in {state.restore_s:.2f} s",
        flush=True,
    )


def _replay_log(state: ServiceState) -> None:
    """Re-insert what the log holds after the restored snapshot; the table's own accounting
    (sequence windows, counters) replays with it, so the result is the table before the crash."""
    table, log = state.table, state.log
    if log is None:
        return
    t0 = time.perf_counter()
    for payload in log.recover(since_tail=table.storage.tail):
        try:
            header, batch = decode(payload, expect_kind=KIND_EXPERIENCE)
        except WireError as exc:  # written by this build after validation: only a bad disk
            table.reject(f"log_{exc.reason}")
            continue
        table.insert(header, batch)
    state.log_replay_s = time.perf_counter() - t0
    if log.replayed_messages or log.torn_records:
        print(
            f"replay: replayed {log.replayed_messages} logged messages "
            f"({log.torn_records} torn records dropped), size {table.storage.size}, in "
            f"{state.log_replay_s:.2f} s",
            flush=True,
        )


def _snapshot(state: ServiceState) -> None:
    """Only the main loop mutates the storage, so it reads it here without the lock.

    The log begins a new segment at this tail first, so the snapshot plus the segments from its
    tail on hold everything; segments older than every kept snapshot are deleted after it."""
    table, cfg, log = state.table, state.cfg, state.log
    if not cfg.snapshot_dir:
        return
    if log is not None:
        log.start_segment(table.storage.tail)
    with table.lock:
        extra = table.snapshot_extra()
    try:
        path, seconds = write_snapshot(
            table.storage, cfg.snapshot_dir, extra=extra, keep=cfg.snapshots_kept
        )
    except OSError as exc:  # a full disk must not end the service; the next period retries
        print(f"replay: snapshot to {cfg.snapshot_dir} failed: {exc}", file=sys.stderr, flush=True)
    else:
        if log is not None:
            kept = complete_snapshots(cfg.snapshot_dir)
            # Only once an older snapshot is there to fall back to: with the first snapshot
            # alone, a corrupt one would otherwise leave nothing before it (scripts/chaos.sh's
            # damaged-snapshot fault).
            if len(kept) >= min(2, cfg.snapshots_kept):
                log.prune(keep_from_tail=min(int(p.name.rsplit("-", 1)[1]) for p in kept))
        state.snapshot_s = seconds
        state.snapshot_unix_s = time.time()
        print(
            f"replay: snapshot of {table.storage.size} transitions to {path} in {seconds:.2f} s",
            flush=True,
        )
