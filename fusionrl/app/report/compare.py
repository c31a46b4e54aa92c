"""Two recipes of one model, side by side: ``fusion compare`` ("one lever at a time,
over seeds, with an interval").

Both results folders hold a sweep's evaluation records of the same model on the same starts
(their digests must agree), each with its own seeds. For every figure the comparison gives
each recipe's estimate and the difference (``against`` minus ``base``), each with a 95%
interval from the report's bootstrap (:class:`fusionrl.app.report.stats.Bootstrap`): every replicate
draws each recipe's seeds on their own and one draw of starts, stratified by what the robot's
lidar sees (:mod:`fusionrl.app.report.strata`) and shared by both, so the difference is paired on
the starts. The verdict is the interval's: ``better`` or ``worse`` only where it is clear of zero.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np

from fusionrl.app.report.load import Seed
from fusionrl.app.report.stats import N_BOOT, Bootstrap, Interval, interval, iqm
from fusionrl.evaluation import EvalError, EvalResult

__all__ = ["FIGURES", "Comparison", "compare", "comparison_table"]

WITHIN_M: Final = 0.10

Outcome = Literal["better", "worse", "undecided"]


@dataclass(frozen=True)
class Figure:
    """One compared figure: the per-episode score it is made of and how it is summarised."""

    label: str
    score: Callable[[EvalResult], np.ndarray]  # (starts,) per-episode values of one seed
    stat: Callable[[np.ndarray], np.ndarray]  # over the last axis
    higher_is_better: bool
    percent: bool  # shown as a percentage


def _mean(x: np.ndarray) -> np.ndarray:
    return np.asarray(np.mean(x, axis=-1))


def _median(x: np.ndarray) -> np.ndarray:
    return np.asarray(np.median(x, axis=-1))


FIGURES: Final[dict[str, Figure]] = {
    "success_rate": Figure("grips", lambda r: r.successes, _mean, True, True),
    "within_10cm": Figure(
        "within 10 cm", lambda r: r.final_distances <= WITHIN_M, _mean, True, True
    ),
    "median_return": Figure("median return", lambda r: r.returns, _median, True, False),
    "iqm_return": Figure("IQM return", lambda r: r.returns, iqm, True, False),
    "loop_rate": Figure("ends in a loop", lambda r: r.loops, _mean, False, True),
    "mean_collisions": Figure(
        "collisions per episode", lambda r: r.collisions, _mean, False, False
    ),
}


@dataclass(frozen=True)
class Row:
    figure: str
    base: Interval
    against: Interval
    difference: Interval
    outcome: Outcome

    def to_dict(self) -> dict[str, Any]:
        iv = lambda i: {"point": i.point, "lo": i.lo, "hi": i.hi}  # noqa: E731
        return {
            "figure": self.figure,
            "base": iv(self.base),
            "against": iv(self.against),
            "difference": iv(self.difference),
            "outcome": self.outcome,
        }


@dataclass(frozen=True)
class Comparison:
    model: str
    sensors: str
    base_seeds: tuple[Seed, ...]
    against_seeds: tuple[Seed, ...]
    n_starts: int
    rows: tuple[Row, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "sensors": self.sensors,
            "base_seeds": list(self.base_seeds),
            "against_seeds": list(self.against_seeds),
            "starts": self.n_starts,
            "rows": [r.to_dict() for r in self.rows],
        }


def _outcome(diff: Interval, higher_is_better: bool) -> Outcome:
    if diff.lo > 0:
        return "better" if higher_is_better else "worse"
    if diff.hi < 0:
        return "worse" if higher_is_better else "better"
    return "undecided"


def _matrix(seeds: dict[Seed, EvalResult], fig: Figure) -> np.ndarray | None:
    rows = [np.asarray(fig.score(seeds[s]), dtype=np.float64) for s in sorted(seeds, key=str)]
    if any(r.size == 0 for r in rows):  # a record from before the loops were measured
        return None
    return np.stack(rows)


def compare(
    base: dict[Seed, EvalResult],
    against: dict[Seed, EvalResult],
    *,
    model: str,
    sensors: str = "all",
    strata: np.ndarray | None = None,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Comparison:
    """Each figure of :data:`FIGURES` for both recipes and their paired difference."""
    if not base or not against:
        raise EvalError(f"{model} ({sensors}): no records in {'base' if not base else 'against'}")
    records = [*base.values(), *against.values()]
    counts = {len(r.returns) for r in records}
    digests = {r.meta.get("configs_sha256") for r in records}
    if len(counts) != 1 or len(digests) != 1:
        raise EvalError(
            f"{model} ({sensors}): the two folders' records ran on different starts (counts "
            f"{sorted(counts)}, digests {sorted(map(str, digests))}); a paired comparison needs "
            "one set of starts (fusion sweep --starts)"
        )
    n = counts.pop()
    boot = Bootstrap(strata if strata is not None else np.zeros(n), n_boot=n_boot, seed=seed)
    rows = []
    for name, fig in FIGURES.items():
        a, b = _matrix(base, fig), _matrix(against, fig)
        if a is None or b is None:
            continue
        ra, rb = boot.replicates("base", a, fig.stat), boot.replicates("against", b, fig.stat)
        pa, pb = float(fig.stat(a.reshape(1, -1))[0]), float(fig.stat(b.reshape(1, -1))[0])
        diff = interval(pb - pa, rb - ra)
        rows.append(
            Row(
                name, interval(pa, ra), interval(pb, rb), diff, _outcome(diff, fig.higher_is_better)
            )
        )
    return Comparison(
        model,
        sensors,
        tuple(sorted(base, key=str)),
        tuple(sorted(against, key=str)),
        n,
        tuple(rows),
    )


def comparison_table(c: Comparison, base_name: str, against_name: str) -> str:
    """The comparison as a markdown table, one row per figure."""

    def fmt(iv: Interval, percent: bool, signed: bool = False) -> str:
        spec = "+.0f" if signed and percent else "+.2f" if signed else ".0f" if percent else ".2f"
        return iv.fmt(spec, 100.0 if percent else 1.0, "%" if percent else "")

    seeds = lambda s: ", ".join(str(v) for v in s)  # noqa: E731
    lines = [
        f"{c.model} ({c.sensors} sensors), {c.n_starts} starts; {base_name}: seeds "
        f"{seeds(c.base_seeds)}; {against_name}: seeds {seeds(c.against_seeds)}",
        "",
        f"| figure | {base_name} | {against_name} | difference | verdict |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for r in c.rows:
        fig = FIGURES[r.figure]
        lines.append(
            f"| {fig.label} | {fmt(r.base, fig.percent)} | {fmt(r.against, fig.percent)} | "
            f"{fmt(r.difference, fig.percent, signed=True)} | {r.outcome} |"
        )
    return "\n".join(lines) + "\n"
