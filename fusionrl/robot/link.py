"""The WiFi link of a corner lidar (Sec. III: each corner Hokuyo sits on a Raspberry Pi that
reaches the robot's Jetson over WiFi), as pure logic with a seeded generator.

Per scan, in this order:

1. **Outage.** Outages start as a Poisson process (mean gap ``outage_every_s``) and last
   ``outage_s`` each: a scan captured during one is lost (an access point rebooting, the Pi
   rejoining the network). The schedule is drawn in time, not per scan, so it is the same
   whatever the scan rate.
2. **Gilbert-Elliott bursts** (Gilbert 1960, Elliott 1963): a two-state Markov chain stepped
   once per scan, good -> bad with ``burst_enter_p``, bad -> good with ``burst_exit_p``; a scan is
   lost with ``loss`` in the good state and ``burst_loss`` in the bad one. With
   ``burst_enter_p = 0`` this is independent loss at rate ``loss``.
3. **Delay.** A delivered scan arrives ``delay_s`` plus an exponential extra delay of mean
   ``jitter_s`` after its capture; with jitter, scans can arrive out of order (the policy node
   keeps the newest by capture time).

A probability of 0 draws nothing, so a perfect link consumes no random numbers. Times are in
seconds on whatever clock the caller uses (wall clock, or the lock-step virtual clock) and
must not go backwards.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusionrl.robot.config import LinkConfig

__all__ = ["DelayLine", "Link"]


class Link:
    """One corner's link: :meth:`send` says when a scan captured at ``t_s`` arrives, or None."""

    def __init__(self, config: LinkConfig, rng: np.random.Generator, *, start_s: float = 0.0):
        self.config = config
        self._rng = rng
        self._bad = False
        self._last_s = start_s
        self.counts = {"sent": 0, "delivered": 0, "lost": 0, "burst": 0, "outage": 0}
        self._outage_start = self._outage_end = float("inf")
        if config.outage_every_s > 0:
            self._outage_start = start_s + float(rng.exponential(config.outage_every_s))
            self._outage_end = self._outage_start + config.outage_s

    def in_outage(self, t_s: float) -> bool:
        """Whether ``t_s`` falls in an outage (advances the schedule up to ``t_s``)."""
        while t_s >= self._outage_end:
            gap = float(self._rng.exponential(self.config.outage_every_s))
            self._outage_start = self._outage_end + gap
            self._outage_end = self._outage_start + self.config.outage_s
        return self._outage_start <= t_s < self._outage_end

    def send(self, t_s: float) -> float | None:
        """Arrival time of a scan captured at ``t_s``, or None when the link loses it."""
        if t_s < self._last_s:
            raise ValueError(f"link time went backwards: {t_s} after {self._last_s}")
        self._last_s = t_s
        cfg = self.config
        self.counts["sent"] += 1
        if self.in_outage(t_s):
            self.counts["outage"] += 1
            return None
        if cfg.burst_enter_p > 0:
            flip = cfg.burst_exit_p if self._bad else cfg.burst_enter_p
            if self._rng.random() < flip:
                self._bad = not self._bad
        p_loss = cfg.burst_loss if self._bad else cfg.loss
        if p_loss > 0 and self._rng.random() < p_loss:
            self.counts["burst" if self._bad else "lost"] += 1
            return None
        delay = cfg.delay_s
        if cfg.jitter_s > 0:
            delay += float(self._rng.exponential(cfg.jitter_s))
        self.counts["delivered"] += 1
        return t_s + delay

    @staticmethod
    def expected_loss(config: LinkConfig) -> float:
        """Long-run share of scans lost by bursts and independent loss (outages aside): the
        chain's stationary bad share ``p / (p + r)`` weighs the two loss rates."""
        p, r = config.burst_enter_p, config.burst_exit_p
        bad = p / (p + r) if p > 0 else 0.0
        return (1 - bad) * config.loss + bad * config.burst_loss

    @staticmethod
    def expected_outage_share(config: LinkConfig) -> float:
        """Long-run share of time in an outage: ``outage_s / (outage_s + outage_every_s)``."""
        if config.outage_every_s <= 0:
            return 0.0
        return config.outage_s / (config.outage_s + config.outage_every_s)


@dataclass(order=True)
class _Held:
    arrival_s: float
    order: int
    payload: Any = field(compare=False)


class DelayLine:
    """Scans in flight: :meth:`put` with an arrival time, :meth:`due` hands back those that have
    arrived by ``now_s``, in arrival order."""

    def __init__(self) -> None:
        self._heap: list[_Held] = []
        self._n = 0

    def put(self, arrival_s: float, payload: Any) -> None:
        heapq.heappush(self._heap, _Held(arrival_s, self._n, payload))
        self._n += 1

    def due(self, now_s: float) -> list[Any]:
        out = []
        while self._heap and self._heap[0].arrival_s <= now_s:
            out.append(heapq.heappop(self._heap).payload)
        return out

    def next_s(self) -> float | None:
        """Arrival time of the next scan in flight (None: none)."""
        return self._heap[0].arrival_s if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)
