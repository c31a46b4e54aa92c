"""The report's statistics: interquartile mean, a bootstrap over seeds and starts, 95%
intervals and the three-way verdict of a claim.

Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice") is the standard
followed: a point estimate is never reported without its interval, the interquartile mean
(IQM: the mean of the middle half of the scores) beside the median, and a claim is decided only
where the interval is clear of its threshold. Numpy only (scipy is not a dependency).

The bootstrap. A model's scores are a (seeds x starts) array: every seed of a model is
evaluated on the same fixed starts. Each replicate draws the seeds with replacement (a model's
own draw) and the starts with replacement within each stratum of starts
(:mod:`fusionrl.app.report.strata`: what the robot's lidar sees at the start), so a replicate keeps
the shipped mix of easy and hard starts. The start draw of a replicate is the same for every model:
a difference between two models is then paired on the shared starts, and the intervals of a
difference are those of the difference, not of two independent figures. With one seed a model's
interval is over the starts alone (it says nothing of another seed).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

__all__ = [
    "CONFIDENCE",
    "N_BOOT",
    "STATISTICS",
    "Bootstrap",
    "Interval",
    "Verdict",
    "all_of",
    "interval",
    "iqm",
    "verdict_above",
    "verdict_below",
    "verdict_within",
]

CONFIDENCE: Final = 0.95
N_BOOT: Final = 2000  # replicates: the 2.5% tail then holds 50 of them

Verdict = Literal["holds", "does not hold", "undecided", "not measured"]
Stat = Callable[[np.ndarray], np.ndarray]


def iqm(x: np.ndarray) -> np.ndarray:
    """Interquartile mean over the last axis: the mean of the scores left once the lowest and
    the highest quarter (``floor(n / 4)`` each) are cut, as scipy's ``trim_mean(x, 0.25)``."""
    a = np.sort(np.asarray(x, dtype=np.float64), axis=-1)
    n = a.shape[-1]
    cut = int(0.25 * n)
    return np.asarray(a[..., cut : n - cut].mean(axis=-1))


def _median(x: np.ndarray) -> np.ndarray:
    return np.asarray(np.median(x, axis=-1))


def _mean(x: np.ndarray) -> np.ndarray:
    return np.asarray(np.mean(x, axis=-1))


# name -> (which per-episode score, the statistic over the pooled seeds x starts)
STATISTICS: Final[dict[str, tuple[str, Stat]]] = {
    "iqm_return": ("returns", iqm),
    "median_return": ("returns", _median),
    "success_rate": ("successes", _mean),
    "within_10cm": ("within", _mean),
}


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap interval (``lo``, ``hi``) at :data:`CONFIDENCE`."""

    point: float
    lo: float
    hi: float

    def fmt(self, spec: str = ".2f", scale: float = 1.0, suffix: str = "") -> str:
        p, lo, hi = (format(scale * v, spec) for v in (self.point, self.lo, self.hi))
        return f"{p}{suffix} [{lo}, {hi}]"


def interval(point: float, replicates: np.ndarray) -> Interval:
    """The percentile interval of ``replicates`` around ``point``."""
    tail = 100 * (1 - CONFIDENCE) / 2
    lo, hi = np.percentile(np.asarray(replicates, dtype=np.float64), [tail, 100 - tail])
    return Interval(float(point), float(lo), float(hi))


def stratified_starts(strata: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, n) start indices: each replicate draws, within each stratum, as many starts as
    the stratum holds, with replacement."""
    strata = np.asarray(strata)
    out = np.empty((n_boot, len(strata)), dtype=np.int64)
    for label in np.unique(strata):
        members = np.flatnonzero(strata == label)
        out[:, members] = members[rng.integers(0, len(members), (n_boot, len(members)))]
    return out


class Bootstrap:
    """The replicates of one report: one start draw shared by every model (paired on the
    starts), one seed draw per model, reused by each of its statistics."""

    def __init__(self, strata: np.ndarray, *, n_boot: int = N_BOOT, seed: int = 0) -> None:
        self.n_boot = n_boot
        self.n_starts = len(strata)
        self._rng = np.random.default_rng(seed)
        self.starts = stratified_starts(strata, n_boot, self._rng)
        self._seed_draws: dict[tuple[object, int], np.ndarray] = {}

    def _seeds(self, key: object, n_seeds: int) -> np.ndarray:
        if (key, n_seeds) not in self._seed_draws:
            self._seed_draws[(key, n_seeds)] = self._rng.integers(
                0, n_seeds, (self.n_boot, n_seeds)
            )
        return self._seed_draws[(key, n_seeds)]

    def replicates(self, key: object, scores: np.ndarray, stat: Stat) -> np.ndarray:
        """(n_boot,) ``stat`` of each replicate of ``scores`` (seeds x starts), pooled over the
        drawn seeds and starts; ``key`` names the model so its seed draw is reused."""
        scores = np.asarray(scores, dtype=np.float64)
        if scores.ndim != 2 or scores.shape[1] != self.n_starts:
            raise ValueError(
                f"scores of {key}: expected (seeds, {self.n_starts}) starts, got {scores.shape}"
            )
        seeds = self._seeds(key, scores.shape[0])
        drawn = scores[seeds[:, :, None], self.starts[:, None, :]]  # (B, seeds, starts)
        return stat(drawn.reshape(self.n_boot, -1))

    def estimate(self, key: object, scores: np.ndarray, stat: Stat) -> Interval:
        """``stat`` of all of ``scores`` with the interval of its replicates."""
        point = float(stat(np.asarray(scores, dtype=np.float64).reshape(1, -1))[0])
        return interval(point, self.replicates(key, scores, stat))


# ------------------------------------------------------------------------------ verdicts


def verdict_above(iv: Interval, threshold: float) -> Verdict:
    """The claim "the figure exceeds ``threshold``": holds when the whole interval is above it,
    does not hold when the whole interval is at or below it, undecided when it spans it."""
    if iv.lo > threshold:
        return "holds"
    if iv.hi <= threshold:
        return "does not hold"
    return "undecided"


def verdict_below(iv: Interval, threshold: float) -> Verdict:
    """The claim "the figure is below ``threshold``" (the mirror of :func:`verdict_above`)."""
    if iv.hi < threshold:
        return "holds"
    if iv.lo >= threshold:
        return "does not hold"
    return "undecided"


def verdict_within(iv: Interval, margin: float) -> Verdict:
    """The claim "the figure (a difference) is within +-``margin``": holds when the whole
    interval lies inside, does not hold when it lies wholly outside on one side."""
    if -margin <= iv.lo and iv.hi <= margin:
        return "holds"
    if iv.lo > margin or iv.hi < -margin:
        return "does not hold"
    return "undecided"


def all_of(verdicts: Mapping[str, Verdict] | list[Verdict]) -> Verdict:
    """A claim about every one of several comparisons: it does not hold if one does not, it
    holds if every one holds, else it is undecided (and not measured without any)."""
    values = list(verdicts.values()) if isinstance(verdicts, Mapping) else list(verdicts)
    if not values or "not measured" in values:
        return "not measured"
    if "does not hold" in values:
        return "does not hold"
    if all(v == "holds" for v in values):
        return "holds"
    return "undecided"
