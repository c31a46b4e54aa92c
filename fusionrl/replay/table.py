"""The replay table: storage, sampler and rate limiter behind one lock, plus ingest bookkeeping.

Reverb describes a table by what to sample (uniform, or prioritized), what to evict (FIFO), its
size and its rate limiter; this class is that description. Zenoh lives in ``service.py``; this
is pure.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusionrl.core.config import ReplayConfig
from fusionrl.core.wire import Header, Priorities, Transitions
from fusionrl.replay.sampling import Admission, PrioritizedSampler, RateLimiter, UniformSampler
from fusionrl.replay.sequence import REJECTED, SenderTrack, Verdict
from fusionrl.replay.storage import Storage


@dataclass
class Counters:
    inserted_transitions: int = 0
    inserted_messages: int = 0
    sampled_transitions: int = 0
    sample_queries: int = 0
    refused_queries: dict[str, int] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)
    # prioritized sampling only: messages on replay/priorities and what became of their entries
    priority_messages: int = 0
    priority_messages_lost: int = 0  # gaps in the learner's sequence numbers
    priority_updates_applied: int = 0
    priority_updates_stale: int = 0  # for a transition evicted (or never stored): ignored
    last_priority_seq: int = -1


class Table:
    """FIFO storage, uniform or prioritized sampling, and the min-size gate / samples-per-insert
    limiter.

    The service inserts decoded messages (:meth:`insert`: a wire header's sequence checks, then
    :meth:`store`); an in-process user (``fusion probe``) stores transitions directly
    (:meth:`store`, :meth:`apply_priorities`). ``seed`` (default ``cfg.seed``) seeds the samplers.
    """

    def __init__(self, cfg: ReplayConfig, *, seed: int | None = None) -> None:
        self.cfg = cfg
        seed = cfg.seed if seed is None else seed
        self.storage = Storage(cfg.capacity, obs_rows=cfg.obs_rows)
        self.sampler = UniformSampler(seed)
        prioritized = cfg.sampling == "prioritized"
        self.priorities = PrioritizedSampler.from_config(cfg, seed=seed) if prioritized else None
        self.limiter = RateLimiter(
            min_size_to_sample=cfg.min_size_to_sample,
            samples_per_insert=cfg.samples_per_insert,
            tolerance=cfg.samples_per_insert_tolerance,
        )
        self.counters = Counters()
        self.senders: dict[str, SenderTrack] = {}
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)

    # ---- ingest --------------------------------------------------------------------------
    def reject(self, reason: str) -> None:
        with self.lock:
            self.counters.rejects[reason] = self.counters.rejects.get(reason, 0) + 1

    def refuse(self, reason: str) -> None:
        """Count a sample query answered with an error (``bad_parameters``, ``busy``); the gate's
        ``not_ready`` and ``rate_limited`` are counted in :meth:`sample`."""
        with self.lock:
            refused = self.counters.refused_queries
            refused[reason] = refused.get(reason, 0) + 1

    def insert(
        self, header: Header, batch: Transitions, *, journal: Callable[[], None] | None = None
    ) -> Verdict:
        """Store a decoded message and return the sequence window's verdict
        (fusionrl/replay/sequence.py): a verdict in ``REJECTED`` (a duplicate, a seq older than the
        window, a suspect jump) is counted and not stored. ``journal`` is called once the message is
        accepted and before it is stored (the service appends it to its log,
        fusionrl/replay/log.py)."""
        with self.changed:
            track = self.senders.setdefault(header.sender, SenderTrack())
            verdict = track.admit(header.epoch, header.seq, window=self.cfg.seq_window)
            if verdict in REJECTED:
                reason = REJECTED[verdict]
                self.counters.rejects[reason] = self.counters.rejects.get(reason, 0) + 1
                return verdict
            if verdict in ("new", "gap", "resync"):  # a restart or a loss: no predecessor
                self.storage.forget_chains(header.sender)
            if journal is not None:
                journal()
            self._store(batch, sender=header.sender)
            track.inserted_transitions += len(batch)
            return verdict

    def store(self, batch: Transitions, *, sender: str) -> None:
        """Store ``batch`` as one message of ``sender``, without a wire header: no sequence
        checks, for an in-process producer that cannot lose or repeat a message."""
        with self.changed:
            self._store(batch, sender=sender)

    def _store(self, batch: Transitions, *, sender: str) -> None:  # under self.changed
        n = len(batch)
        s = self.storage
        head, tail = s.head, s.tail
        s.insert(batch, sender=sender)
        if self.priorities is not None:
            self.priorities.track(head_before=head, tail_before=tail, head=s.head, tail=s.tail)
        self.limiter.on_insert(n)
        self.counters.inserted_transitions += n
        self.counters.inserted_messages += 1
        self.changed.notify_all()

    # ---- sample --------------------------------------------------------------------------
    def sample(
        self, n: int, *, wait_s: float, batch_size: int | None = None
    ) -> Transitions | Admission:
        """``n`` drawn transitions, waiting up to ``wait_s`` for the gate and limiter.

        Prioritized, the batch carries each draw's insert index and importance weight, the
        weights normalised per minibatch of ``batch_size`` (default ``n``).
        """
        with self.changed:
            verdict = self.limiter.check(size=self.storage.size, n=n)
            if not verdict.ok:
                self.changed.wait_for(
                    lambda: self.limiter.check(size=self.storage.size, n=n).ok, timeout=wait_s
                )
                verdict = self.limiter.check(size=self.storage.size, n=n)
            if not verdict.ok:
                refused = self.counters.refused_queries
                refused[verdict.reason] = refused.get(verdict.reason, 0) + 1
                return verdict
            s = self.storage
            if self.priorities is None:
                batch = s.gather(self.sampler.offsets(s.size, n))
            else:
                index, weight = self.priorities.sample(
                    n, head=s.head, tail=s.tail, batch_size=batch_size
                )
                batch = s.gather(index - s.head)
                batch.sample_index = index.astype(np.uint64)
                batch.sample_weight = weight
            self.limiter.on_sample(n)
            self.counters.sampled_transitions += n
            self.counters.sample_queries += 1
            return batch

    def update_priorities(self, header: Header, p: Priorities) -> None:
        """Apply a learner's new |TD| (prioritized only); stale entries are ignored, counted."""
        if self.priorities is None:
            return
        with self.lock:
            c = self.counters
            c.priority_messages += 1
            if c.last_priority_seq >= 0 and header.seq > c.last_priority_seq + 1:
                c.priority_messages_lost += header.seq - c.last_priority_seq - 1
            c.last_priority_seq = header.seq
            self._apply_priorities(p.index, p.td_abs, p.learner_step, p.total_updates)

    def apply_priorities(
        self, index: np.ndarray, td_abs: np.ndarray, *, learner_step: int, total_updates: int
    ) -> None:
        """New |TD| of the draws at insert indices ``index`` and the learner's progress (beta
        anneals on it), without a wire header (prioritized only; stale entries counted)."""
        if self.priorities is None:
            return
        with self.lock:
            self._apply_priorities(index, td_abs, learner_step, total_updates)

    def _apply_priorities(  # under self.lock, prioritized
        self, index: np.ndarray, td_abs: np.ndarray, learner_step: int, total_updates: int
    ) -> None:
        assert self.priorities is not None
        s, c = self.storage, self.counters
        applied, stale = self.priorities.update(index, td_abs, head=s.head, tail=s.tail)
        self.priorities.set_progress(learner_step, total_updates)
        c.priority_updates_applied += applied
        c.priority_updates_stale += stale

    # ---- state for snapshots and info ----------------------------------------------------
    def restored(self, extra: dict[str, Any]) -> None:
        """After a snapshot restore: the totals, every sender's sequence baseline, and
        (prioritized) every live transition at priority 1, since priorities are not in the
        snapshot (docs/replay.md)."""
        self.senders = {
            name: SenderTrack.from_json(d) for name, d in extra.get("senders", {}).items()
        }
        self.counters.inserted_messages = int(extra.get("inserted_messages", 0))
        self.counters.inserted_transitions = int(extra.get("inserted_transitions", 0))
        self.counters.sampled_transitions = int(extra.get("sampled_transitions", 0))
        self.limiter.inserted = int(extra.get("limiter_inserted", self.storage.size))
        self.limiter.sampled = int(extra.get("limiter_sampled", 0))
        if self.priorities is not None:
            self.priorities.reset(head=self.storage.head, tail=self.storage.tail)

    def snapshot_extra(self) -> dict[str, Any]:
        return {
            "senders": {name: t.to_json() for name, t in self.senders.items()},
            "inserted_messages": self.counters.inserted_messages,
            "inserted_transitions": self.counters.inserted_transitions,
            "sampled_transitions": self.counters.sampled_transitions,
            "limiter_inserted": self.limiter.inserted,
            "limiter_sampled": self.limiter.sampled,
        }
