"""Percentile summaries of timings, the one form the robot side's records and traces give them
in: ``{"p50": ..., "p99": ..., "max": ..., "n": ...}`` (None for each figure of an empty set)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ["quantile_summary"]


def quantile_summary(
    values: Iterable[float], qs: Sequence[float] = (0.5, 0.99)
) -> dict[str, float | None]:
    """The ``qs`` quantiles of ``values`` (keys ``p50``, ``p90``, ...), their max and count."""
    v = np.asarray(list(values), dtype=float)
    keys = [f"p{round(100 * q)}" for q in qs]
    if v.size == 0:
        return {**dict.fromkeys(keys), "max": None, "n": 0}
    out: dict[str, float | None] = {
        k: float(np.quantile(v, q)) for k, q in zip(keys, qs, strict=True)
    }
    return {**out, "max": float(v.max()), "n": int(v.size)}
