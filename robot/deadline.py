"""Each lidar's own fusion deadline, learned from when its scans arrive (real time). Pure logic:
no zenoh, no clock of its own (the caller passes the times).

The fixed window waits for every lidar until ``wait_s`` (50 ms) after the tick opened. A lossy
link then costs the whole window on every tick that loses a scan, although a scan that does come
comes within a few milliseconds. :class:`LinkDeadlines` learns, per lidar, how long this tick's
scan can still be expected, and the policy node waits for each lidar only that long.

For each lidar it keeps the delays of its recent scans, ``arrival - open``: the arrival on the
node's clock, less the grid point of the tick the scan belongs to (its capture stamp rounded to
the nearest grid point). Only scans of the tick being decided, or of the one just decided, count
(one of an older tick is stale anyway). That lidar's deadline, as an offset from the tick's
opening, is::

    min(wait_s, max(floor_s, quantile(delays, q) + margin_s))

and ``wait_s`` until it has ``warmup`` delays. A lost scan never arrives and adds nothing, so
loss does not lengthen a deadline; only delay does. A scan that arrives after its deadline still
enters the window: a link that slows down gets its longer deadline back after a few late scans
(with 200 delays, q = 0.99 lies between the 2nd and 3rd largest, so the third slow scan lifts
it), and one whose delays pass ``wait_s`` ends at the fixed window. A link that speeds up keeps
its longer deadline until the slow delays have left the window: that costs latency, not scans.

The defaults and why:

- ``window`` 200 delays: 20 s of a perfect link at 10 Hz, about 28 s at 30% loss. Enough for a
  99th percentile that is not just the maximum, short enough to follow a link that changes.
- ``quantile`` 0.99: the deadline covers all but about one scan in a hundred (before the
  margin); a loss of 1% of the scans a link does deliver, which the margin mostly buys back.
- ``margin_s`` 2 ms: above the wake-up jitter of a condition wait and of one router hop on a
  loaded machine (about a millisecond each), small against the 50 ms it replaces.
- ``floor_s`` 2 ms: a scan crosses the router twice on its way here (about 1 ms a hop at the
  median); a deadline shorter than that would drop scans that are on time.
- ``warmup`` 10 delays: one second of a perfect link, so a run's first ticks keep the fixed
  window for only a few ticks; with so few delays the quantile is their maximum.

**Late scans.** A scan that arrives after its tick was decided, but within ``wait_s`` of the
tick's opening, is one the fixed window would have used: information the adaptive deadline cost.
It is counted per lidar (:attr:`LinkDeadlines.late`). A scan that arrives after its own deadline
while the node still waits for another lidar is used, and not counted. With ``adaptive=False``
every deadline is ``wait_s`` (the fixed window) and nothing is late.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from fusion.spec import NUM_SENSORS

__all__ = [
    "DEFAULT_FLOOR_S",
    "DEFAULT_MARGIN_S",
    "DEFAULT_QUANTILE",
    "DEFAULT_WARMUP",
    "DEFAULT_WINDOW",
    "LinkDeadlines",
]

DEFAULT_WINDOW = 200
DEFAULT_QUANTILE = 0.99
DEFAULT_MARGIN_S = 0.002
DEFAULT_FLOOR_S = 0.002
DEFAULT_WARMUP = 10


class LinkDeadlines:
    """The learned deadline of each lidar and the scans it cost (see the module's docstring)."""

    def __init__(
        self,
        *,
        tick_s: float,
        wait_s: float,
        adaptive: bool = True,
        window: int = DEFAULT_WINDOW,
        quantile: float = DEFAULT_QUANTILE,
        margin_s: float = DEFAULT_MARGIN_S,
        floor_s: float = DEFAULT_FLOOR_S,
        warmup: int = DEFAULT_WARMUP,
        sensors: int = NUM_SENSORS,
    ) -> None:
        if tick_s <= 0:
            raise ValueError(f"tick_s must be > 0, got {tick_s}")
        if wait_s < 0:
            raise ValueError(f"wait_s must be >= 0, got {wait_s}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {quantile}")
        if margin_s < 0 or floor_s < 0:
            raise ValueError(f"margin_s and floor_s must be >= 0, got {margin_s}, {floor_s}")
        self.tick_s = tick_s
        self.wait_s = wait_s
        self.adaptive = adaptive
        self.quantile = quantile
        self.margin_s = margin_s
        self.floor_s = floor_s
        self.warmup = max(1, min(warmup, window))
        self._delays: list[deque[float]] = [deque(maxlen=window) for _ in range(sensors)]
        self._offsets: list[float | None] = [None] * sensors  # cached; None: recompute
        self.late = [0] * sensors  # after their tick's decision, within wait_s
        self._decided: int | None = None  # the newest tick decided

    def tick_of(self, capture_s: float) -> int:
        """The tick a scan belongs to: its capture stamp's nearest grid point."""
        return round(capture_s / self.tick_s)

    def offset_s(self, sensor: int) -> float:
        """How long after a tick opens the node waits for this lidar's scan (s)."""
        if not self.adaptive:
            return self.wait_s
        cached = self._offsets[sensor]
        if cached is None:
            delays = self._delays[sensor]
            if len(delays) < self.warmup:
                cached = self.wait_s
            else:
                q = float(np.quantile(np.fromiter(delays, float, len(delays)), self.quantile))
                cached = min(self.wait_s, max(self.floor_s, q + self.margin_s))
            self._offsets[sensor] = cached
        return cached

    def offsets_s(self) -> list[float]:
        return [self.offset_s(i) for i in range(len(self._delays))]

    def observations(self, sensor: int) -> int:
        """How many delays the lidar's deadline is learned from now."""
        return len(self._delays[sensor])

    def arrival(self, sensor: int, *, capture_s: float, arrival_s: float) -> bool | None:
        """Note a scan's arrival. Returns None for a scan of a tick older than the newest one
        decided (ignored), True for one of the newest decided tick that came within
        ``wait_s`` (late: counted), else False."""
        tick = self.tick_of(capture_s)
        if self._decided is not None and tick < self._decided:
            return None
        delay = arrival_s - tick * self.tick_s
        self._delays[sensor].append(delay)
        self._offsets[sensor] = None
        if tick == self._decided and delay <= self.wait_s:
            self.late[sensor] += 1
            return True
        return False

    def decided(self, tick: int) -> None:
        """Tick ``tick`` was decided: a scan of it that comes from now on came too late."""
        if self._decided is None or tick > self._decided:
            self._decided = tick
