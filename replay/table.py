"""The replay table: storage, sampler and rate limiter behind one lock, plus ingest bookkeeping.

Reverb describes a table by what to sample (uniform), what to evict (FIFO), its size and its
rate limiter; this class is that description. Zenoh lives in ``service.py``; this is pure.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from fusion.config import ReplayConfig
from fusion.wire import Header, Transitions
from replay.sampling import Admission, RateLimiter, UniformSampler
from replay.storage import Storage


@dataclass
class SenderTrack:
    """Per-actor sequence numbers: gaps are lost batches (docs/architecture.md: rare loss under
    load)."""

    last_seq: int = -1
    lost_batches: int = 0
    duplicate_batches: int = 0
    late_batches: int = 0
    restarts: int = 0
    inserted_transitions: int = 0


@dataclass
class Counters:
    inserted_transitions: int = 0
    inserted_messages: int = 0
    sampled_transitions: int = 0
    sample_queries: int = 0
    refused_queries: dict[str, int] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)


class Table:
    """FIFO storage, uniform sampling, and the min-size gate / samples-per-insert limiter."""

    def __init__(self, cfg: ReplayConfig) -> None:
        self.cfg = cfg
        self.storage = Storage(cfg.capacity, obs_rows=cfg.obs_rows)
        self.sampler = UniformSampler(cfg.seed)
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

    def insert(self, header: Header, batch: Transitions) -> bool:
        """Store a decoded message; False (and counted) for a duplicate."""
        with self.changed:
            track = self.senders.setdefault(header.sender, SenderTrack())
            seq = header.seq
            if track.last_seq >= 0:
                if seq == 0 and track.last_seq > 0:
                    track.restarts += 1  # the actor restarted: a new sequence
                    self.storage.forget_chains(header.sender)
                elif seq == track.last_seq:
                    track.duplicate_batches += 1
                    self.counters.rejects["duplicate"] = (
                        self.counters.rejects.get("duplicate", 0) + 1
                    )
                    return False
                elif seq < track.last_seq:
                    track.late_batches += 1  # counted as lost when its gap was seen
                    track.lost_batches = max(0, track.lost_batches - 1)
                elif seq > track.last_seq + 1:
                    track.lost_batches += seq - track.last_seq - 1
                    self.storage.forget_chains(header.sender)
            if seq >= track.last_seq or seq == 0:
                track.last_seq = seq
            n = len(batch)
            self.storage.insert(batch, sender=header.sender)
            self.limiter.on_insert(n)
            track.inserted_transitions += n
            self.counters.inserted_transitions += n
            self.counters.inserted_messages += 1
            self.changed.notify_all()
            return True

    # ---- sample --------------------------------------------------------------------------
    def sample(self, n: int, *, wait_s: float) -> Transitions | Admission:
        """``n`` uniformly drawn transitions, waiting up to ``wait_s`` for the gate and limiter."""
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
            batch = self.storage.gather(self.sampler.offsets(self.storage.size, n))
            self.limiter.on_sample(n)
            self.counters.sampled_transitions += n
            self.counters.sample_queries += 1
            return batch

    # ---- state for snapshots and info ----------------------------------------------------
    def restore_counters(self, extra: dict[str, int]) -> None:
        self.counters.inserted_transitions = int(extra.get("inserted_transitions", 0))
        self.counters.sampled_transitions = int(extra.get("sampled_transitions", 0))
        self.limiter.inserted = int(extra.get("limiter_inserted", self.storage.size))
        self.limiter.sampled = int(extra.get("limiter_sampled", 0))

    def snapshot_extra(self) -> dict[str, int]:
        return {
            "inserted_transitions": self.counters.inserted_transitions,
            "sampled_transitions": self.counters.sampled_transitions,
            "limiter_inserted": self.limiter.inserted,
            "limiter_sampled": self.limiter.sampled,
        }
