"""What to sample and when: the uniform and the prioritized sampler, and Reverb's rate limiter.

All are pure (no zenoh, no storage) so they are tested alone. Vocabulary from DeepMind
Reverb (``reverb/rate_limiters.py``): ``min_size_to_sample``, ``samples_per_insert`` and an
error buffer (here ``tolerance``, in sampled transitions).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fusionrl.replay.sumtree import SumTree

if TYPE_CHECKING:
    from fusionrl.core.config import ReplayConfig


class UniformSampler:
    """Offsets drawn uniformly with replacement from ``0..size-1`` (paper Sec. V: uniform)."""

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def offsets(self, size: int, n: int) -> np.ndarray:
        if size < 1:
            raise ValueError(f"cannot sample {n} from an empty table")
        return self._rng.integers(0, size, size=n, dtype=np.int64)


class PrioritizedSampler:
    """Proportional prioritized replay (Schaul et al. 2016, Sec. 3.3 and 3.4) over FIFO slots.

    A transition is named by its **insert index** (``Storage``'s transition sequence number,
    which only grows); its slot is ``index % capacity`` and it is live while
    ``head <= index < tail``. The sum tree holds p_i^alpha per slot, with
    p_i = |TD_i| + ``eps``; P(i) = p_i^alpha / sum_k p_k^alpha.

    * A new transition gets the largest priority seen so far (1 at first), so it is sampled at
      least once soon (the paper's Algorithm 1, line 6).
    * FIFO eviction: a slot overwritten by a new transition takes the new one's priority; a
      slot evicted without being overwritten (``Storage`` frees rows) drops to 0.
    * An update for an index that is no longer (or not yet) live is ignored and counted as
      stale: its slot may already hold another transition.
    * The importance-sampling weight of a draw is w_i = (N P(i))^-beta, divided by the largest
      w in its minibatch (as Dopamine's prioritized replay does), so weights lie in (0, 1]
      without a second, minimum tree. beta rises linearly from ``beta`` to ``beta_final`` with
      the learner's progress (:meth:`set_progress`; the learner sends its step).
    """

    def __init__(
        self,
        capacity: int,
        *,
        alpha: float = 0.6,
        beta: float = 0.4,
        beta_final: float = 1.0,
        eps: float = 1e-6,
        seed: int = 0,
    ) -> None:
        for name, v in (("alpha", alpha), ("beta", beta), ("beta_final", beta_final)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"priority_{name}={v} must lie in [0, 1]")
        if not eps > 0.0:
            raise ValueError(f"priority_eps={eps} must be > 0 (a zero priority is never drawn)")
        self.capacity = capacity
        self.alpha = alpha
        self.beta_initial = beta
        self.beta_final = beta_final
        self.eps = eps
        self.tree = SumTree(capacity)
        self.max_priority = 1.0  # of p^alpha: what a new transition gets
        self.progress = 0.0
        self._rng = np.random.default_rng(seed)

    @classmethod
    def from_config(cls, cfg: ReplayConfig, *, seed: int | None = None) -> PrioritizedSampler:
        return cls(
            cfg.capacity,
            alpha=cfg.priority_alpha,
            beta=cfg.priority_beta,
            beta_final=cfg.priority_beta_final,
            eps=cfg.priority_eps,
            seed=cfg.seed if seed is None else seed,
        )

    @property
    def beta(self) -> float:
        return self.beta_initial + (self.beta_final - self.beta_initial) * self.progress

    def set_progress(self, learner_step: int, total_updates: int) -> None:
        """Anneal beta over the learner's budget: ``learner_step / total_updates``, in [0, 1]."""
        self.progress = min(1.0, max(0.0, learner_step / max(1, total_updates)))

    def track(self, *, head_before: int, tail_before: int, head: int, tail: int) -> None:
        """After an insert moved the live range from [head_before, tail_before) to [head, tail).

        New live transitions get the max priority; slots evicted and not refilled get 0.
        """
        cap = self.capacity
        new = np.arange(max(tail_before, head), tail, dtype=np.int64) % cap
        gone = np.arange(max(head_before, head - cap), head, dtype=np.int64) % cap
        if gone.size:
            gone = gone[~np.isin(gone, new)]
        self.tree.update(
            np.concatenate((gone, new)),
            np.concatenate((np.zeros(gone.size), np.full(new.size, self.max_priority))),
        )

    def reset(self, *, head: int, tail: int) -> None:
        """Every live transition at the max priority (after a snapshot restore), the rest 0."""
        self.tree.clear()
        self.track(head_before=head, tail_before=head, head=head, tail=tail)

    def sample(
        self, n: int, *, head: int, tail: int, batch_size: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``n`` draws: (insert index int64, importance weight float32), in minibatches of
        ``batch_size`` (default ``n``), each stratified over the table and normalised alone."""
        size = tail - head
        if size < 1:
            raise ValueError(f"cannot sample {n} from an empty table")
        bs = batch_size or n
        slots = self.tree.sample(n, self._rng, strata=bs)
        index = head + (slots - head) % self.capacity
        prob = self.tree.get(slots) / self.tree.total
        w = (size * prob) ** -self.beta
        if n % bs == 0:
            w = (w.reshape(-1, bs) / w.reshape(-1, bs).max(axis=1, keepdims=True)).reshape(-1)
        else:
            w = w / w.max()
        return index, w.astype(np.float32)

    def update(
        self, index: np.ndarray, td_abs: np.ndarray, *, head: int, tail: int
    ) -> tuple[int, int]:
        """New priorities (|TD| + eps)^alpha for live ``index``; returns (applied, stale)."""
        index = np.asarray(index).astype(np.int64, copy=False)
        live = (index >= head) & (index < tail)
        p = (np.asarray(td_abs, dtype=np.float64)[live] + self.eps) ** self.alpha
        if p.size:
            self.tree.update(index[live] % self.capacity, p)
            self.max_priority = max(self.max_priority, float(p.max()))
        return int(p.size), int(index.size - p.size)

    def stats(self, size: int) -> dict[str, float]:
        """Priority figures for the stats record (of p^alpha, what sampling uses)."""
        return {
            "priority_mean": self.tree.total / size if size else 0.0,
            "priority_max": self.max_priority,
            "priority_beta": self.beta,
        }


@dataclass(frozen=True)
class Admission:
    """The limiter's answer: ``ok``, or why not (``reason`` is a counter name)."""

    ok: bool
    reason: str = ""
    detail: str = ""


class RateLimiter:
    """Gate on table size, and optionally pace sampling to inserting (Reverb's SampleToInsertRatio).

    A request for ``n`` sampled transitions is admitted when the table holds at least
    ``min_size_to_sample`` and, with ``samples_per_insert`` set,

        sampled + n <= samples_per_insert * (inserted - min_size_to_sample) + tolerance

    Unlike Reverb, inserts are never blocked (actors publish with BLOCK and a blocked replay
    would stall every actor): only the learner is paced. Because inserts always proceed, the
    only way to wait forever is for the actors to stop; every wait has a timeout anyway.
    """

    def __init__(
        self,
        *,
        min_size_to_sample: int,
        samples_per_insert: float | None = None,
        tolerance: float = 0.0,
    ) -> None:
        if min_size_to_sample < 1:
            raise ValueError(f"min_size_to_sample={min_size_to_sample} must be >= 1")
        if samples_per_insert is not None:
            if samples_per_insert <= 0:
                raise ValueError(f"samples_per_insert={samples_per_insert} must be > 0")
            if tolerance < max(1.0, samples_per_insert):
                # Reverb's rule: a smaller buffer can refuse the very next sample forever.
                raise ValueError(
                    f"samples_per_insert_tolerance={tolerance} must be >= "
                    f"max(1, samples_per_insert={samples_per_insert})"
                )
        self.min_size_to_sample = min_size_to_sample
        self.samples_per_insert = samples_per_insert
        self.tolerance = tolerance
        self.inserted = 0
        self.sampled = 0

    def on_insert(self, n: int) -> None:
        self.inserted += n

    def on_sample(self, n: int) -> None:
        self.sampled += n

    def check(self, *, size: int, n: int) -> Admission:
        if size < self.min_size_to_sample:
            return Admission(
                False, "not_ready", f"size {size} < min_size_to_sample {self.min_size_to_sample}"
            )
        if self.samples_per_insert is None:
            return Admission(True)
        allowed = (
            self.samples_per_insert * (self.inserted - self.min_size_to_sample) + self.tolerance
        )
        if self.sampled + n > allowed:
            return Admission(
                False,
                "rate_limited",
                f"sampled {self.sampled} + {n} > samples_per_insert {self.samples_per_insert} x "
                f"(inserted {self.inserted} - min_size {self.min_size_to_sample}) + tolerance "
                f"{self.tolerance:g}",
            )
        return Admission(True)

    def inserts_needed(self, n: int) -> float:
        """Further inserts before a request of ``n`` passes the ratio (0 when it already does)."""
        if self.samples_per_insert is None:
            return 0.0
        allowed = (
            self.samples_per_insert * (self.inserted - self.min_size_to_sample) + self.tolerance
        )
        return max(0.0, (self.sampled + n - allowed) / self.samples_per_insert)
