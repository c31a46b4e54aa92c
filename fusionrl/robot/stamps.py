"""How old each lidar's scans are when they reach the policy node, by the stamp they carry: the
one view the robot side has of the clocks of the hosts it spans. Pure logic: the caller passes
the times.

For each scan, ``lag = arrival (this host's clock) - capture stamp (the sensor host's clock)``,
which is the link's latency plus the offset between the two clocks. Over a stats period the
smallest lag is the tightest bound on that offset one-way timing gives (the fastest scan had
the least latency, as NTP reasons), and the median is what the fusion window sees. Two cases
are counted, and logged on their first occurrence and every 100th after:

- **future**: a stamp later than its arrival by more than :data:`FUTURE_TOLERANCE_S` (the sender's
  clock runs ahead: every age the node computes for it is too small, and it looks present
  longer than it is);
- **stale**: a scan older than ``max_age_s`` on arrival (a clock behind, or a link too slow): the
  node will treat it as absent at once.

On one machine the clock is shared and both stay 0; lock-step mode stamps virtual time and is
not checked.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from fusionrl.core.spec import SENSORS

__all__ = ["FUTURE_TOLERANCE_S", "StampCheck"]

log = logging.getLogger(__name__)

FUTURE_TOLERANCE_S = 0.002  # well above a shared clock's jitter, below NTP's LAN error


class StampCheck:
    def __init__(self, *, max_age_s: float) -> None:
        self.max_age_s = max_age_s
        self.future = [0] * len(SENSORS)
        self.stale = [0] * len(SENSORS)
        self._lags: list[list[float]] = [[] for _ in SENSORS]

    def observe(self, sensor: int, *, stamp_s: float, arrival_s: float) -> str | None:
        """Note one scan; returns ``"future"`` or ``"stale"`` when it is one, else None."""
        lag = arrival_s - stamp_s
        self._lags[sensor].append(lag)
        kind, counts = None, None
        if lag < -FUTURE_TOLERANCE_S:
            kind, counts = "future", self.future
        elif lag > self.max_age_s:
            kind, counts = "stale", self.stale
        if kind is None or counts is None:
            return None
        counts[sensor] += 1
        if counts[sensor] % 100 == 1:
            log.warning(
                "%s: a scan stamped %.1f ms %s its arrival (%d such so far): check the clocks "
                "(NTP or PTP) of the sensor's host and this one",
                SENSORS[sensor],
                1000 * abs(lag),
                "after" if kind == "future" else "before",
                counts[sensor],
            )
        return kind

    def record(self) -> dict[str, Any]:
        """The period's figures by sensor (None without scans); starts a new period."""
        rec: dict[str, Any] = {}
        for i, name in enumerate(SENSORS):
            lags = np.asarray(self._lags[i])
            rec[f"policy/stamp_lag_s_min[{name}]"] = float(lags.min()) if lags.size else None
            rec[f"policy/stamp_lag_s_p50[{name}]"] = (
                float(np.quantile(lags, 0.5)) if lags.size else None
            )
            rec[f"policy/future_stamps[{name}]"] = self.future[i]
            rec[f"policy/stale_stamps[{name}]"] = self.stale[i]
            self._lags[i].clear()
        return rec
