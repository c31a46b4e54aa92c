"""What to sample and when: a uniform sampler and Reverb's samples-per-insert rate limiter.

Both are pure (no zenoh, no storage) so they are tested alone. Vocabulary from DeepMind
Reverb (``reverb/rate_limiters.py``): ``min_size_to_sample``, ``samples_per_insert`` and an
error buffer (here ``tolerance``, in sampled transitions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class UniformSampler:
    """Offsets drawn uniformly with replacement from ``0..size-1`` (paper Sec. V: uniform)."""

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def offsets(self, size: int, n: int) -> np.ndarray:
        if size < 1:
            raise ValueError(f"cannot sample {n} from an empty table")
        return self._rng.integers(0, size, size=n, dtype=np.int64)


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
