"""Each lidar's own fusion deadline, learned from when its scans arrive (real time). Pure logic:
no zenoh, no clock of its own (the caller passes the times).

The fixed window waits for every lidar until ``wait_s`` (50 ms) after the tick opened. A lossy
link then costs the whole window on every tick that loses a scan, although a scan that does come
comes within a few milliseconds. :class:`LinkDeadlines` learns, per lidar, how long this tick's
scan can still be expected, and the policy node waits for each lidar only that long.

**Relative to the tick's first scan.** A tick's scans share most of their delay: the plant's
step and capture, and any moment the machine is busy before they are sent. What differs between
lidars is their own path (a WiFi hop, a slower driver). So the deadline is an offset from the
arrival of the tick's first scan, whichever lidar sent it. For each lidar the module keeps the
offsets of its recent scans, ``arrival - first arrival of that tick`` (the tick a scan belongs
to: its capture stamp's nearest grid point), and that lidar's deadline is::

    first arrival + min(wait_s, max(floor_s, quantile(offsets, q) + margin_s))

and never later than ``wait_s`` after the tick opened. Until a scan of the tick has come, the
node waits up to ``wait_s``. A lidar with fewer than ``warmup`` offsets gets ``wait_s``. Only
scans of the tick being decided, or of the one just decided, count (one of an older tick is
stale anyway). A lost scan never arrives and adds nothing, so loss does not lengthen a deadline;
only a lidar's own delay does, and a hiccup that delays the whole tick moves its first arrival
and its deadlines with it, instead of lifting every deadline for the next 200 scans.

**Silent lidars.** A lidar that has sent no scan of the last ``silent_ticks`` ticks (a dead
sensor, an outage, one that never started) is not waited for at all: it would cost ``wait_s``
on every tick and bring nothing. Its first scan back is used if the node is still waiting for
another lidar, else counted late; from the next tick on it is waited for again.

A scan that arrives after its deadline still enters the window: a link that slows down gets
its longer deadline back after a few late scans (with 200 offsets, q = 0.99 lies between the
2nd and 3rd largest, so the third slow scan lifts it), and one whose offsets pass ``wait_s``
ends at the fixed window. A link that speeds up keeps its longer deadline until the slow
offsets have left the window: that costs latency, not scans.

The defaults and why:

- ``window`` 200 offsets: 20 s of a perfect link at 10 Hz, about 28 s at 30% loss. Enough for
  a 99th percentile that is not just the maximum, short enough to follow a link that changes.
- ``quantile`` 0.99: the deadline covers all but about one scan in a hundred (before the
  margin), which the margin mostly buys back.
- ``margin_s`` 2 ms: above the wake-up jitter of a condition wait and of one router hop on a
  loaded machine (about a millisecond each), small against the 50 ms it replaces.
- ``floor_s`` 1 ms: two lidars' scans of one tick rarely come less than that apart, and one
  that comes with the first needs no wait at all.
- ``warmup`` 3 offsets: with so few the quantile is about their maximum, which a slow link
  lifts after a few late scans anyway (above). Every tick before it that loses a scan waits the
  whole window: with 10 (the first default) that was about 11 ticks of a 30-start run at 30%
  loss, 0.9% of its 1,240 ticks, and alone set the run's p99 (12 ms against 8.5 ms with 3, the
  same traffic replayed: docs/robot.md).
- ``worth`` 0.2 (below, Loss): chosen on two traces of our own wire (30% loss and bursts: p99
  from opening to decision 8.6 and 8.8 ms, against 11.5 and 13.9 at quantile 0.99 and 10
  offsets of warm-up), and checked on two of the ROS 2 wire's that it was not chosen on (9.6
  and 8.4 ms, against 18.4 and 9.4), at one or two more late scans per lidar in a run
  (``scripts/deadline_rules.py`` on ``results/robot/latency/traces/choosing/``).
- ``silent_ticks`` 10: one second without a scan. At 30% independent loss ten losses in a row
  happen once in about 170,000 ticks; a Gilbert-Elliott burst of mean 5 scans rarely lasts 10.

**Loss.** On a lossy link a scan still missing late in the window is more likely lost than
slow, so waiting for it is mostly waiting for nothing. The module learns each link's loss
``p``: the share of the last ``window`` closed ticks (ticks some scan came for) whose scan from
that lidar never came, counted once ``LOSS_WARMUP`` (10) ticks have closed: a second, so that
a run's first few losses are not taken for the link's rate (20 was tried: the same scans, and
2 s more of the higher quantile, which a 30-start run's p99 sees). A scan still missing ``t``
after the first is on its way with probability ``(1 - p) S(t) / (p + (1 - p) S(t))``, ``S(t)``
the share of the link's arrived scans that came later than ``t``. With ``worth`` > 0 the lidar
is waited for while that chance is at least ``worth``: until ``S(t) = worth p / ((1 - worth)
(1 - p))``, that is to the quantile ``1 - worth p / ((1 - worth)(1 - p))`` of its offsets (never
above ``quantile``) instead of ``quantile``.
A lossless link (``p`` = 0) keeps ``quantile``: a scan it has not sent yet is a slow one, and
comes. At 30% loss and ``worth`` 0.2 the level is 0.89: the slowest tenth of the scans that
come are given up on, and a lost scan costs the wait to the 89th percentile instead of the 99th.

**Late scans.** A scan that arrives after its tick was decided, but within ``wait_s`` of the
tick's opening, is one the fixed window would have used: information the adaptive deadline
cost. It is counted per lidar (:attr:`LinkDeadlines.late`). A scan that arrives after its own
deadline while the node still waits for another lidar is used, and not counted. With
``adaptive=False`` every deadline is ``wait_s`` after the tick opened (the fixed window), no
lidar is silent, and nothing is late.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from fusionrl.core.spec import NUM_SENSORS

__all__ = [
    "DEFAULT_FLOOR_S",
    "DEFAULT_MARGIN_S",
    "DEFAULT_QUANTILE",
    "DEFAULT_SILENT_TICKS",
    "DEFAULT_WARMUP",
    "DEFAULT_WINDOW",
    "DEFAULT_WORTH",
    "LinkDeadlines",
]

DEFAULT_WINDOW = 200
DEFAULT_QUANTILE = 0.99
DEFAULT_MARGIN_S = 0.002
DEFAULT_FLOOR_S = 0.001
DEFAULT_WARMUP = 3
DEFAULT_SILENT_TICKS = 10
DEFAULT_WORTH = 0.2
LOSS_WARMUP = 10  # closed ticks before a link's loss is estimated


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
        silent_ticks: int = DEFAULT_SILENT_TICKS,
        worth: float = DEFAULT_WORTH,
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
        if silent_ticks < 1:
            raise ValueError(f"silent_ticks must be >= 1, got {silent_ticks}")
        if not 0.0 <= worth < 1.0:
            raise ValueError(f"worth must be in [0, 1), got {worth}")
        self.tick_s = tick_s
        self.wait_s = wait_s
        self.adaptive = adaptive
        self.quantile = quantile
        self.margin_s = margin_s
        self.floor_s = floor_s
        self.warmup = max(1, min(warmup, window))
        self.silent_ticks = silent_ticks
        self.worth = worth
        self._offsets: list[deque[float]] = [deque(maxlen=window) for _ in range(sensors)]
        self._deadline: list[float | None] = [None] * sensors  # cached; None: recompute
        self._newest: list[int | None] = [None] * sensors  # the newest tick each lidar sent
        self._first: dict[int, float] = {}  # tick -> arrival of its first scan
        self._sent: dict[int, set[int]] = {}  # tick -> the lidars whose scan of it came
        self._came: list[deque[bool]] = [deque(maxlen=window) for _ in range(sensors)]
        self.late = [0] * sensors  # after their tick's decision, within wait_s
        self._decided: int | None = None  # the newest tick decided

    def tick_of(self, capture_s: float) -> int:
        """The tick a scan belongs to: its capture stamp's nearest grid point."""
        return round(capture_s / self.tick_s)

    def offset_s(self, sensor: int) -> float:
        """How long after the tick's first scan the node waits for this lidar's (s); wait_s
        before it has learned (and always, with ``adaptive=False``, from the tick's opening)."""
        if not self.adaptive:
            return self.wait_s
        cached = self._deadline[sensor]
        if cached is None:
            offsets = self._offsets[sensor]
            if len(offsets) < self.warmup:
                cached = self.wait_s
            else:
                level = self.level(sensor)
                q = float(np.quantile(np.fromiter(offsets, float, len(offsets)), level))
                cached = min(self.wait_s, max(self.floor_s, q + self.margin_s))
            self._deadline[sensor] = cached
        return cached

    def loss(self, sensor: int) -> float:
        """The share of the recent ticks (that some scan came for) whose scan from this lidar
        never came; 0 before ``LOSS_WARMUP`` ticks were closed."""
        came = self._came[sensor]
        if len(came) < min(LOSS_WARMUP, came.maxlen or LOSS_WARMUP):
            return 0.0
        return 1.0 - sum(came) / len(came)

    def level(self, sensor: int) -> float:
        """The quantile of the offsets that the lidar is waited for: ``quantile``, or lower on
        a lossy link when ``worth`` > 0 (the module's docstring, Loss)."""
        p = self.loss(sensor)
        if self.worth <= 0.0 or p <= 0.0:
            return self.quantile
        if p >= 1.0:
            return 0.0
        tail = self.worth * p / ((1.0 - self.worth) * (1.0 - p))
        return max(0.0, min(self.quantile, 1.0 - tail))

    @property
    def next_tick(self) -> int:
        """The tick after the newest decided one (0 before any)."""
        return 0 if self._decided is None else self._decided + 1

    def silent(self, sensor: int, tick: int) -> bool:
        """Whether the lidar sent no scan of the ``silent_ticks`` ticks before ``tick``."""
        newest = self._newest[sensor]
        return self.adaptive and (newest is None or tick - newest > self.silent_ticks)

    def until_s(self, tick: int) -> list[float]:
        """Per lidar, the time (on the node's clock) until which tick ``tick`` waits for its
        scan: never after ``wait_s`` past the tick's opening; a silent lidar's is the opening."""
        open_s = tick * self.tick_s
        cap = open_s + self.wait_s
        if not self.adaptive:
            return [cap] * len(self._offsets)
        first = self._first.get(tick)
        out = []
        for i in range(len(self._offsets)):
            if self.silent(i, tick):
                out.append(open_s)
            elif first is None or len(self._offsets[i]) < self.warmup:
                out.append(cap)
            else:
                out.append(min(cap, first + self.offset_s(i)))
        return out

    def observations(self, sensor: int) -> int:
        """How many offsets the lidar's deadline is learned from now."""
        return len(self._offsets[sensor])

    def arrival(self, sensor: int, *, capture_s: float, arrival_s: float) -> bool | None:
        """Note a scan's arrival. Returns None for a scan of a tick older than the newest one
        decided, or a second scan of one tick from the same lidar (ignored); True for one of the
        newest decided tick that came within ``wait_s`` of its opening (late: counted); else
        False."""
        tick = self.tick_of(capture_s)
        if self._decided is not None and tick < self._decided:
            return None
        sent = self._sent.setdefault(tick, set())
        if sensor in sent:  # a second scan of one tick from one lidar: no delay, not late
            return None
        sent.add(sensor)
        first = self._first.setdefault(tick, arrival_s)
        self._offsets[sensor].append(arrival_s - first)
        self._deadline[sensor] = None
        newest = self._newest[sensor]
        self._newest[sensor] = tick if newest is None else max(newest, tick)
        late = tick == self._decided and arrival_s - tick * self.tick_s <= self.wait_s
        if late and self.adaptive:
            self.late[sensor] += 1
            return True
        return False

    def decided(self, tick: int) -> None:
        """Tick ``tick`` was decided: a scan of it that comes from now on came too late."""
        if self._decided is None or tick > self._decided:
            self._decided = tick
            for old in [t for t in self._first if t < tick]:
                del self._first[old]
            for old in sorted(t for t in self._sent if t < tick):  # closed: what came, came
                sent = self._sent.pop(old)
                for i, came in enumerate(self._came):
                    came.append(i in sent)
                    if self.worth > 0.0:
                        self._deadline[i] = None
