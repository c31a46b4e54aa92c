"""Every figure of the report with its interval: the evaluations as (seeds x starts) scores, one
bootstrap over them (:mod:`fusionrl.app.report.stats`), the tables of intervals overall and per
stratum of starts (:mod:`fusionrl.app.report.strata`), and what a partial sweep lacks."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from fusionrl.app.report.load import MODEL_ORDER, Key, Seed, order_keys
from fusionrl.app.report.stats import N_BOOT, STATISTICS, Bootstrap, Interval, interval
from fusionrl.app.report.strata import STRATA
from fusionrl.core.spec import SENSOR_SETS
from fusionrl.evaluation import WITHIN_M, EvalError, EvalResult

__all__ = [
    "TARGET_SEEDS",
    "Analysis",
    "Scores",
    "coverage",
    "interval_rows",
    "interval_table",
    "stratum_rows",
    "stratum_table",
]

# What a full reproduction holds: every model of Table I on every sensor set of
# Fig. 5, at least five seeds each (Agarwal et al. 2021 report 3-10 runs; 5 is this project's).
TARGET_SEEDS: Final = 5
FUSED: Final = ("early-small", "early-large", "late-concat", "late-conv", "late-acc", "acc-dp")


@dataclass(frozen=True)
class Scores:
    """One model and sensor set: per training seed (rows) and start (columns), the return,
    whether it gripped and whether it ended within 10 cm."""

    seeds: tuple[Seed, ...]
    returns: np.ndarray
    successes: np.ndarray
    within: np.ndarray

    @classmethod
    def of(cls, seeds: dict[Seed, EvalResult]) -> Scores:
        order = sorted(seeds, key=lambda s: -1 if s is None else s)
        lengths = {len(seeds[s].returns) for s in order}
        if len(lengths) != 1:
            raise EvalError(f"the seeds {order} were evaluated on different numbers of starts")
        return cls(
            seeds=tuple(order),
            returns=np.stack([seeds[s].returns for s in order]).astype(np.float64),
            successes=np.stack([seeds[s].successes for s in order]).astype(np.float64),
            within=np.stack([seeds[s].final_distances <= WITHIN_M for s in order]).astype(
                np.float64
            ),
        )

    def get(self, score: str) -> np.ndarray:
        return np.asarray(getattr(self, score))

    def subset(self, starts: np.ndarray) -> Scores:
        return Scores(
            self.seeds, self.returns[:, starts], self.successes[:, starts], self.within[:, starts]
        )


class Analysis:
    """The evaluations of one report and their bootstrap: every key on the same starts (the
    records' configuration digests agree), strata of those starts, one shared start draw."""

    def __init__(
        self,
        evals: dict[Key, dict[Seed, EvalResult]],
        strata: np.ndarray | None = None,
        *,
        n_boot: int = N_BOOT,
        seed: int = 0,
    ) -> None:
        self.scores = {k: Scores.of(v) for k, v in evals.items()}
        starts = {s.returns.shape[1] for s in self.scores.values()}
        digests = {r.meta.get("configs_sha256") for v in evals.values() for r in v.values()}
        if len(starts) > 1 or len(digests) > 1:
            raise EvalError(
                "the evaluations were run on different starts (counts "
                f"{sorted(starts)}, configuration digests {sorted(map(str, digests))}); "
                "paired comparisons need one set of starts: keep one per --evals folder"
            )
        self.n_starts = starts.pop() if starts else 0
        self.strata = np.asarray(strata) if strata is not None else np.full(self.n_starts, "all")
        if len(self.strata) != self.n_starts:
            raise ValueError(f"{len(self.strata)} strata for {self.n_starts} starts")
        self.n_boot, self._seed = n_boot, seed
        self.boot = Bootstrap(self.strata, n_boot=n_boot, seed=seed)
        self._sub: dict[str, Bootstrap] = {}

    def has(self, key: Key) -> bool:
        return key in self.scores

    def replicates(self, key: Key, stat: str, stratum: str | None = None) -> tuple[float, Any]:
        """(point, (n_boot,) replicates) of statistic ``stat`` (:data:`STATISTICS`) for ``key``,
        over every start or those of one ``stratum`` (a bootstrap of its own, still shared by
        every key, so differences stay paired)."""
        score, fn = STATISTICS[stat]
        scores = self.scores[key]
        boot = self.boot
        if stratum is not None:
            members = np.flatnonzero(self.strata == stratum)
            scores = scores.subset(members)
            if stratum not in self._sub:
                self._sub[stratum] = Bootstrap(
                    np.zeros(len(members)), n_boot=self.n_boot, seed=self._seed + 1
                )
            boot = self._sub[stratum]
        values = scores.get(score)
        point = float(fn(values.reshape(1, -1))[0])
        return point, boot.replicates(key, values, fn)

    def estimate(self, key: Key, stat: str, stratum: str | None = None) -> Interval:
        point, reps = self.replicates(key, stat, stratum)
        return interval(point, reps)

    def difference(self, a: Key, b: Key, stat: str, stratum: str | None = None) -> Interval:
        """``stat`` of ``a`` minus that of ``b``, paired on the shared starts."""
        pa, ra = self.replicates(a, stat, stratum)
        pb, rb = self.replicates(b, stat, stratum)
        return interval(pa - pb, ra - rb)

    def iqr(self, key: Key) -> float:
        """Interquartile range of ``key``'s returns, pooled over seeds and starts."""
        q25, q75 = np.quantile(self.scores[key].returns, [0.25, 0.75])
        return float(q75 - q25)


def _seed_text(seeds: Iterable[Seed]) -> str:
    seeds = list(seeds)
    if seeds == [None]:
        return "1 (unrecorded)"
    return f"{len(seeds)} ({', '.join('?' if s is None else str(s) for s in seeds)})"


def interval_rows(analysis: Analysis) -> list[dict[str, Any]]:
    """One row per (model, sensors): seeds, starts and each statistic with its interval."""
    rows = []
    for key in order_keys(analysis.scores):
        sc = analysis.scores[key]
        row: dict[str, Any] = {
            "model": key[0],
            "sensors": key[1],
            "seeds": list(sc.seeds),
            "starts": analysis.n_starts,
        }
        for stat in STATISTICS:
            iv = analysis.estimate(key, stat)
            row[stat] = {"point": iv.point, "lo": iv.lo, "hi": iv.hi}
        rows.append(row)
    return rows


def _iv(d: dict[str, float]) -> Interval:
    return Interval(d["point"], d["lo"], d["hi"])


def interval_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| model | sensors | seeds | starts per seed | IQM return | median return "
        "| success rate | within 10 cm |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['sensors']} | {_seed_text(r['seeds'])} | {r['starts']} "
            f"| {_iv(r['iqm_return']).fmt()} | {_iv(r['median_return']).fmt()} "
            f"| {_iv(r['success_rate']).fmt('.0f', 100, '%')} "
            f"| {_iv(r['within_10cm']).fmt('.0f', 100, '%')} |"
        )
    return "\n".join(lines)


def stratum_rows(analysis: Analysis) -> list[dict[str, Any]]:
    """Per stratum of starts and fused model (all sensors): the model's success rate and IQM
    return there, and its difference from single's on the same starts."""
    single = ("single", "all")
    rows: list[dict[str, Any]] = []
    strata = list(dict.fromkeys(analysis.strata.tolist()))
    strata.sort(key=lambda s: STRATA.index(s) if s in STRATA else len(STRATA))
    for stratum in strata:
        n = int(np.sum(analysis.strata == stratum))
        for model in ("single", *FUSED):
            key = (model, "all")
            if not analysis.has(key):
                continue
            row: dict[str, Any] = {"stratum": stratum, "starts": n, "model": model}
            for stat in ("success_rate", "iqm_return"):
                iv = analysis.estimate(key, stat, stratum)
                row[stat] = {"point": iv.point, "lo": iv.lo, "hi": iv.hi}
                if model != "single" and analysis.has(single):
                    d = analysis.difference(key, single, stat, stratum)
                    row[f"{stat}_minus_single"] = {"point": d.point, "lo": d.lo, "hi": d.hi}
            rows.append(row)
    return rows


def stratum_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| robot's lidar at the start | starts | model | success rate | IQM return "
        "| success rate minus single's | IQM return minus single's |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        ds = r.get("success_rate_minus_single")
        dr = r.get("iqm_return_minus_single")
        lines.append(
            f"| {r['stratum']} | {r['starts']} | {r['model']} "
            f"| {_iv(r['success_rate']).fmt('.0f', 100, '%')} | {_iv(r['iqm_return']).fmt()} "
            f"| {'' if ds is None else _iv(ds).fmt('+.0f', 100, '%')} "
            f"| {'' if dr is None else _iv(dr).fmt('+.2f')} |"
        )
    return "\n".join(lines)


def coverage(evals: dict[Key, dict[Seed, EvalResult]]) -> list[str]:
    """What the evaluations lack of a full reproduction (:data:`TARGET_SEEDS` seeds of every
    model on every sensor set), one sentence per model; empty when nothing is missing."""
    lines = []
    for model in (m for m in MODEL_ORDER if m != "random"):
        present = {s: evals[(model, s)] for s in SENSOR_SETS if (model, s) in evals}
        if not present:
            lines.append(f"{model}: no evaluation")
            continue
        missing_sets = [s for s in SENSOR_SETS if s not in present]
        seeds = sorted(
            {sd for v in present.values() for sd in v}, key=lambda s: -1 if s is None else s
        )
        known = [s for s in seeds if s is not None]
        parts = []
        if None in seeds:
            parts.append("its training seed is not recorded")
        if len(seeds) < TARGET_SEEDS:
            parts.append(
                f"{len(seeds)} of {TARGET_SEEDS} seeds"
                + (f" ({', '.join(map(str, known))})" if known else "")
            )
        if missing_sets:
            parts.append(f"no evaluation with sensors {', '.join(missing_sets)}")
        uneven = [s for s, v in present.items() if len(v) != len(seeds)]
        if uneven:
            parts.append(f"not every seed evaluated with sensors {', '.join(uneven)}")
        if parts:
            lines.append(f"{model}: " + "; ".join(parts))
    if ("random", "all") not in evals:
        lines.append("random: no evaluation (the claim against random is not measured)")
    return lines
