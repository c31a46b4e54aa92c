"""Where a real-time tick's time goes: every scan's arrival and every decision, per tick, and
the deadline rules replayed on them. Pure logic: no zenoh, no clock of its own.

The policy node (``robot.trace_path``) keeps a :class:`TickTrace`: for each tick the arrival of
each lidar's scan (seconds after the tick opened; None for one that never came, by the time the
tick left the trace), what each lidar was waited for until, and when the node decided. A scan
that came after the decision is in it too: the trace tells a lost scan from a late one. The
lines are JSON, one tick each (:data:`TRACE_SCHEMA`).

:func:`summarize_ticks` says where the time went: the first scan's delay, the wait after it, which
lidar ended the wait (its scan, or its deadline passing while it was missing), and the
percentiles of each. :func:`replay_trace` runs a deadline rule on the same arrivals, as if the node
had used it: the decision time of every tick and the scans it would have missed. The arrivals
do not depend on the rule (the sensors send when they send), so one recorded run compares any
number of rules on identical traffic, which two runs on a shared machine never give.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from fusionrl.core.spec import NUM_SENSORS, SENSORS
from fusionrl.robot.deadline import DEFAULT_QUANTILE, LinkDeadlines
from fusionrl.robot.quantiles import quantile_summary

__all__ = [
    "TRACE_SCHEMA",
    "WORTHS",
    "Replayed",
    "TickRecord",
    "TickTrace",
    "compare_rules",
    "read_trace",
    "replay_trace",
    "summarize_ticks",
]

TRACE_SCHEMA = "fusion.tick-trace/1"


@dataclass
class TickRecord:
    """One tick: times in seconds after the tick opened (its grid point)."""

    tick: int
    arrivals: list[float | None] = field(default_factory=lambda: [None] * NUM_SENSORS)
    until: list[float] | None = None  # per lidar: waited for until (None: not decided)
    decided: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "tick": self.tick,
            "arrivals": self.arrivals,
            "until": self.until,
            "decided": self.decided,
        }

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> TickRecord:
        arrivals = [None if a is None else float(a) for a in doc["arrivals"]]
        if len(arrivals) != NUM_SENSORS:
            raise ValueError(f"tick {doc.get('tick')}: {len(arrivals)} arrivals, not {NUM_SENSORS}")
        until = doc.get("until")
        decided = doc.get("decided")
        return cls(
            tick=int(doc["tick"]),
            arrivals=arrivals,
            until=None if until is None else [float(u) for u in until],
            decided=None if decided is None else float(decided),
        )


def _us(seconds: float) -> float:
    return round(seconds, 6)  # a microsecond: finer than any clock the trace compares


class TickTrace:
    """The node's record of its ticks; writes a tick once no scan of it can still matter (two
    ticks after its decision, or on :meth:`close`)."""

    KEEP_TICKS = 2  # a scan of tick k arriving after k + 2 opened is one of no use to anybody

    def __init__(
        self, out: TextIO, *, tick_s: float, wait_s: float, settings: dict[str, Any] | None = None
    ) -> None:
        self.out = out
        self.tick_s = tick_s
        self._ticks: dict[int, TickRecord] = {}
        self._done = -math.inf  # every tick up to this one is written
        self.written = 0
        head = {
            "schema": TRACE_SCHEMA,
            "tick_s": tick_s,
            "wait_s": wait_s,
            "sensors": SENSORS,
            "settings": settings or {},
        }
        out.write(json.dumps(head))
        out.write("\n")

    def _get(self, tick: int) -> TickRecord:
        rec = self._ticks.get(tick)
        if rec is None:
            rec = self._ticks[tick] = TickRecord(tick)
        return rec

    def arrival(self, sensor: int, *, tick: int, arrival_s: float) -> None:
        """A scan of ``tick`` from ``sensor`` arrived at ``arrival_s`` (the node's clock)."""
        if tick <= self._done:
            return  # of a tick already written: of no use to anybody
        rec = self._get(tick)
        if rec.arrivals[sensor] is None:  # a duplicate keeps the first
            rec.arrivals[sensor] = _us(arrival_s - tick * self.tick_s)

    def decision(self, tick: int, *, until_s: Sequence[float], decided_s: float) -> None:
        """Tick ``tick`` was decided at ``decided_s``, having waited for each lidar until
        ``until_s`` (absolute times)."""
        open_s = tick * self.tick_s
        rec = self._get(tick)
        rec.until = [_us(u - open_s) for u in until_s]
        rec.decided = _us(decided_s - open_s)
        self._done = max(self._done, tick - self.KEEP_TICKS)
        for old in sorted(t for t in self._ticks if t <= self._done):
            self._write(self._ticks.pop(old))

    def _write(self, rec: TickRecord) -> None:
        if rec.decided is None:
            return  # arrivals of a tick the node never decided (before its first, skipped)
        self.out.write(json.dumps(rec.to_json()) + "\n")
        self.written += 1

    def close(self) -> None:
        for tick in sorted(self._ticks):
            self._write(self._ticks.pop(tick))
        self.out.flush()


def read_trace(path: str | Path) -> tuple[dict[str, Any], list[TickRecord]]:
    """``(head, decided ticks)`` of a trace file (the head: tick_s, wait_s, the deadline
    settings the node ran with); ValueError names a bad line."""
    lines = Path(path).read_text().splitlines()
    if not lines:
        raise ValueError(f"{path}: empty")
    head = json.loads(lines[0])
    if head.get("schema") != TRACE_SCHEMA:
        raise ValueError(f"{path}: not a {TRACE_SCHEMA} file (schema {head.get('schema')!r})")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        try:
            out.append(TickRecord.from_json(json.loads(line)))
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}:{n}: {exc}") from None
    return head, out


def _q(values: Iterable[float]) -> dict[str, float | None]:
    return quantile_summary(values, (0.5, 0.9, 0.99))


def _ended_by(rec: TickRecord) -> str:
    """What ended a tick's wait: ``scan:<s>`` (the last scan it waited for came), ``deadline:<s>``
    (a lidar still missing passed its deadline), or ``all`` (nothing to wait for)."""
    assert rec.until is not None and rec.decided is not None
    best, what = -math.inf, "all"
    for i, name in enumerate(SENSORS):
        a, u = rec.arrivals[i], rec.until[i]
        if a is not None and a <= rec.decided + 1e-9:
            if a > best:
                best, what = a, f"scan:{name}"
        elif u > best:
            best, what = u, f"deadline:{name}"
    return what


def summarize_ticks(ticks: Sequence[TickRecord]) -> dict[str, Any]:
    """Where the time of the decided ticks went (seconds after each tick opened); a tick that
    no scan came for (the plant between episodes) is only counted."""
    decided: list[tuple[TickRecord, float, float]] = []  # (tick, its first scan, its decision)
    for r in ticks:
        came = [a for a in r.arrivals if a is not None]
        if r.decided is not None and came:
            decided.append((r, min(came), r.decided))
    ended: dict[str, list[float]] = {}
    for r, _, at in decided:
        ended.setdefault(_ended_by(r), []).append(at)
    per_sensor = {}
    for i, name in enumerate(SENSORS):
        arrived = [(a, at) for r, _, at in decided if (a := r.arrivals[i]) is not None]
        per_sensor[name] = {
            "arrival_s": _q(a for a, _ in arrived),
            "lost": len(decided) - len(arrived),
            "late": sum(1 for a, at in arrived if a > at + 1e-9),
        }
    return {
        "ticks": len(decided),
        "ticks_without_scans": sum(1 for r in ticks if all(a is None for a in r.arrivals)),
        "decided_s": _q(at for _, _, at in decided),
        "first_scan_s": _q(first for _, first, _ in decided),
        "wait_after_first_s": _q(at - first for _, first, at in decided),
        "ended_by": {k: {"ticks": len(v), **_q(v)} for k, v in sorted(ended.items())},
        "sensors": per_sensor,
    }


@dataclass
class Replayed:
    """A rule replayed on a trace: each tick's decision time (after its opening) and the scans
    it would have decided without although they came (late)."""

    decided_s: list[float]
    late: list[int]

    def figures(self) -> dict[str, Any]:
        return {"decided_s": _q(self.decided_s), "late": dict(zip(SENSORS, self.late, strict=True))}


def replay_trace(
    ticks: Sequence[TickRecord],
    make: Callable[[], LinkDeadlines],
    *,
    settle_ticks: int = 20,
) -> Replayed:
    """Run the deadline rule ``make()`` on the trace's arrivals: per tick, in arrival order, the
    node waits for every lidar until its scan comes or its deadline (as
    :class:`LinkDeadlines` computes it at that moment) passes; scans of a tick arrive whether
    or not it was decided (late ones still teach the rule, as in the node). The first
    ``settle_ticks`` decisions (the rule's warm-up, which a node pays once and a short trace
    would weigh heavily) teach the rule and are left out of the figures."""
    rule = make()
    tick_s = rule.tick_s
    decided_s: list[float] = []
    late = [0] * NUM_SENSORS
    for rec in sorted(ticks, key=lambda r: r.tick):
        k, open_s = rec.tick, rec.tick * tick_s
        events = sorted((a, i) for i, a in enumerate(rec.arrivals) if a is not None)
        if not events:  # no scan captured for it (the plant between episodes): no decision
            rule.decided(k)
            continue
        have = [False] * NUM_SENSORS
        now = 0.0  # after the opening
        j = 0
        while True:
            until = [u - open_s for u in rule.until_s(k)]
            waiting = [until[i] for i in range(NUM_SENSORS) if not have[i]]
            end = max(waiting, default=now)
            if j < len(events) and events[j][0] <= max(end, now):
                a, i = events[j]
                j += 1
                now = max(now, a)
                rule.arrival(i, capture_s=open_s, arrival_s=open_s + a)
                have[i] = True
                continue
            now = max(now, end)
            break
        rule.decided(k)
        if settle_ticks > 0:
            settle_ticks -= 1
        else:
            decided_s.append(now)
        for a, i in events[j:]:  # after the decision: late if the node was still within wait_s
            if rule.arrival(i, capture_s=open_s, arrival_s=open_s + a):
                late[i] += 1
    return Replayed(decided_s, late)


WORTHS = (0.05, 0.1, 0.2, 0.3)


def compare_rules(ticks: Sequence[TickRecord], head: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The fixed window, the rule the node ran (its settings in the trace's head) without the
    loss-aware level (worth 0) and with each of :data:`WORTHS`, replayed on the same arrivals
    (:func:`replay_trace`)."""
    tick_s, wait_s = float(head["tick_s"]), float(head["wait_s"])
    ran = {k: v for k, v in head.get("settings", {}).items() if k not in ("adaptive", "worth")}

    def make(**extra: Any) -> Callable[[], LinkDeadlines]:
        return lambda: LinkDeadlines(tick_s=tick_s, wait_s=wait_s, **ran, **extra)

    q = f"q{ran.get('quantile', DEFAULT_QUANTILE):g}"
    rules = {"fixed": make(adaptive=False), f"{q}, worth 0": make(worth=0.0)}
    rules.update({f"worth {w:g}": make(worth=w) for w in WORTHS})
    return {name: replay_trace(ticks, m).figures() for name, m in rules.items()}
