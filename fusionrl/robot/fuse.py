"""Fusion of what arrived: the newest scan of each lidar, and at each tick the observation the
networks take, ``(scans (3, 128) float32, present (3,) bool)``.

A lidar is **present** at a decision when its newest scan was captured at most ``max_age_s``
before it; otherwise it is absent and its row is zeros (the arena's convention for an offline
sensor, docs/arena.md, and what DropPath trained ``acc-dp`` for, Sec. IV-C). Scans are ordered
by capture time, not by sequence number, so a node that restarts (a new epoch, seq from 0) is
used again at once, and a scan overtaken by a newer one (link jitter) is counted and ignored.
Pure logic: no zenoh, no clock of its own (the caller passes the times).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fusionrl.core.spec import NUM_BEAMS, NUM_SENSORS, SENSORS
from fusionrl.robot.scan import Scan

__all__ = ["Fused", "SensorTable"]


@dataclass(frozen=True)
class Fused:
    scans: npt.NDArray[np.float32]  # (3, 128)
    present: npt.NDArray[np.bool_]  # (3,)
    ages_s: npt.NDArray[np.float64]  # (3,) age of the newest scan (inf: none yet)
    capture_s: npt.NDArray[np.float64]  # (3,) its capture time (nan: none yet)


class SensorTable:
    """The newest scan per lidar and the counts the policy node publishes."""

    def __init__(self, *, max_age_s: float) -> None:
        if max_age_s <= 0:
            raise ValueError(f"max_age_s must be > 0, got {max_age_s}")
        self.max_age_s = max_age_s
        self._newest: list[Scan | None] = [None] * NUM_SENSORS
        self.accepted = [0] * NUM_SENSORS
        self.overtaken = [0] * NUM_SENSORS  # older than the scan held: arrived out of order
        self.restarts = [0] * NUM_SENSORS  # a new epoch seen after the first one
        self.rejected: Counter[str] = Counter()  # "<sensor>.<reason>"

    def offer(self, scan: Scan) -> bool:
        """Keep ``scan`` if it is newer than the one held; False when it is not."""
        held = self._newest[scan.sensor]
        if held is not None and scan.capture_time_s <= held.capture_time_s:
            self.overtaken[scan.sensor] += 1
            return False
        if held is not None and scan.epoch != held.epoch:
            self.restarts[scan.sensor] += 1
        self._newest[scan.sensor] = scan
        self.accepted[scan.sensor] += 1
        return True

    def reject(self, sensor: int, reason: str) -> None:
        """Count a malformed message on ``sensor``'s key (it is never used)."""
        self.rejected[f"{SENSORS[sensor]}.{reason}"] += 1

    def complete(self, since_s: float) -> bool:
        """Whether every lidar has a scan captured at or after ``since_s`` (a tick is whole)."""
        return all(self.fresh(i, since_s) for i in range(NUM_SENSORS))

    def fresh(self, sensor: int, since_s: float) -> bool:
        """Whether ``sensor``'s newest scan was captured at or after ``since_s``."""
        scan = self._newest[sensor]
        return scan is not None and scan.capture_time_s >= since_s

    def newest(self, sensor: int) -> Scan | None:
        return self._newest[sensor]

    def fuse(self, now_s: float) -> Fused:
        """The observation at ``now_s``: present where the newest scan is at most max_age old."""
        scans = np.zeros((NUM_SENSORS, NUM_BEAMS), dtype=np.float32)
        present = np.zeros(NUM_SENSORS, dtype=bool)
        ages = np.full(NUM_SENSORS, np.inf)
        capture = np.full(NUM_SENSORS, np.nan)
        for i, scan in enumerate(self._newest):
            if scan is None:
                continue
            capture[i] = scan.capture_time_s
            ages[i] = now_s - scan.capture_time_s
            if ages[i] <= self.max_age_s:
                present[i] = True
                scans[i] = scan.ranges
        return Fused(scans, present, ages, capture)
