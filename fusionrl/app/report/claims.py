"""The paper's claims (Sec. V-B, V-C), each a paired comparison on the shared starts with a
three-way verdict: holds (the 95% interval clears the threshold), does not hold (it lies wholly
on the other side), undecided (it spans the threshold). A claim whose evaluations are missing
reads "not measured".

The criteria were fixed before any result was seen and are the single-seed report's, on the
interquartile mean of the returns (Agarwal et al. 2021) in place of the median: the IQM uses
half the episodes where the median uses one or two, so its interval is the tighter one. Where a
criterion has a margin (on par: a quarter of the reference's IQR of returns) the margin is the
point estimate, fixed, and only the difference carries an interval.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from fusionrl.app.report.analysis import FUSED, Analysis
from fusionrl.app.report.load import Key
from fusionrl.app.report.stats import (
    Interval,
    Verdict,
    all_of,
    interval,
    verdict_above,
    verdict_below,
    verdict_within,
)
from fusionrl.core.spec import ARCHITECTURES
from fusionrl.evaluation import WITHIN_M

__all__ = ["check_claims"]

STAT = "iqm_return"
SINGLE: Key = ("single", "all")
DQN_FUSED = tuple(m for m in FUSED if m != "acc-dp")  # the models of Fig. 4


def check_claims(analysis: Analysis) -> list[dict[str, Any]]:
    """Every claim: its text, criterion, verdict, and the numbers behind it (each difference
    with its interval)."""
    claims: list[dict[str, Any]] = []

    def add(claim: str, criterion: str, verdict: Verdict, detail: str) -> None:
        claims.append(
            {"claim": claim, "criterion": criterion, "verdict": verdict, "detail": detail}
        )

    a = analysis
    fused = [m for m in DQN_FUSED if a.has((m, "all"))]
    missing = [m for m in DQN_FUSED if m not in fused]
    absent = f"; not measured: {', '.join(missing)}" if missing else ""

    # 1. Fused models beat single (Fig. 4)
    if a.has(SINGLE) and fused:
        diffs = {m: a.difference((m, "all"), SINGLE, STAT) for m in fused}
        add(
            "Fused models beat single (Fig. 4)",
            "every fused model's IQM return (all sensors) minus single's above 0",
            all_of({m: verdict_above(iv, 0.0) for m, iv in diffs.items()}),
            ", ".join(f"{m} {iv.fmt('+.2f')}" for m, iv in diffs.items()) + absent,
        )
    else:
        add(
            "Fused models beat single (Fig. 4)",
            "every fused model's IQM return (all sensors) minus single's above 0",
            "not measured",
            "needs single and a fused model",
        )

    # 2. Early and late fusion are close (Fig. 4)
    early = [(m, "all") for m in fused if m.startswith("early")]
    late = [(m, "all") for m in fused if m.startswith("late")]
    criterion = (
        "abs(mean early IQM - mean late IQM) minus half abs(mean fused IQM - single's) below 0"
    )
    if early and late and a.has(SINGLE):

        def closeness(v: Callable[[Key], Any]) -> Any:
            mean_e = np.mean([v(k) for k in early], axis=0)
            mean_l = np.mean([v(k) for k in late], axis=0)
            gap = np.mean([v(k) for k in early + late], axis=0) - v(SINGLE)
            return np.abs(mean_e - mean_l) - np.abs(gap) / 2

        iv = _combine(a, closeness)
        add(
            "Early and late fusion are close (Fig. 4)",
            criterion,
            verdict_below(iv, 0.0),
            f"difference {iv.fmt('+.2f')}{absent}",
        )
    else:
        add(
            "Early and late fusion are close (Fig. 4)",
            criterion,
            "not measured",
            "needs single, an early and a late model",
        )

    # 3. The bigger models are slightly better (Fig. 4)
    big = [(m, "all") for m in ("early-large", "late-concat") if m in fused]
    small = [(m, "all") for m in ("early-small", "late-conv", "late-acc") if m in fused]
    criterion = "mean IQM of early-large and late-concat minus that of the smaller fused above 0"
    if big and small:
        iv = _combine(
            a,
            lambda v: np.mean([v(k) for k in big], axis=0) - np.mean([v(k) for k in small], axis=0),
        )
        add(
            "The bigger models are slightly better (Fig. 4)",
            criterion,
            verdict_above(iv, 0.0),
            f"big minus small {iv.fmt('+.2f')}{absent}",
        )
    else:
        add(
            "The bigger models are slightly better (Fig. 4)",
            criterion,
            "not measured",
            "needs a big and a small fused model",
        )

    # 4. late-acc with the robot's sensor alone does worse than random (Fig. 5)
    la_r, rnd = ("late-acc", "robot"), ("random", "all")
    criterion = "IQM return of late-acc (robot) minus random's below 0"
    if a.has(la_r) and a.has(rnd):
        iv = a.difference(la_r, rnd, STAT)
        add(
            "late-acc with the robot's sensor alone does worse than random (Fig. 5)",
            criterion,
            verdict_below(iv, 0.0),
            f"late-acc robot minus random {iv.fmt('+.2f')}",
        )
    else:
        add(
            "late-acc with the robot's sensor alone does worse than random (Fig. 5)",
            criterion,
            "not measured",
            "needs late-acc (robot) and random",
        )

    # 5-6. acc-dp on par with single (robot only), close to late-acc (all sensors)
    for claim, key, ref in (
        (
            "acc-dp with the robot's sensor alone is on par with single (Fig. 5)",
            ("acc-dp", "robot"),
            SINGLE,
        ),
        (
            "acc-dp with all sensors is close to late-acc (Fig. 5)",
            ("acc-dp", "all"),
            ("late-acc", "all"),
        ),
    ):
        criterion = f"abs(IQM return difference) at most a quarter of {ref[0]}'s IQR"
        if a.has(key) and a.has(ref):
            iv = a.difference(key, ref, STAT)
            margin = 0.25 * a.iqr(ref)
            add(
                claim,
                criterion,
                verdict_within(iv, margin),
                f"{key[0]} ({key[1]}) minus {ref[0]} {iv.fmt('+.2f')}, margin +-{margin:.2f}",
            )
        else:
            add(claim, criterion, "not measured", f"needs {key[0]} ({key[1]}) and {ref[0]}")

    # 7. More than half of the episodes end within 10 cm (Fig. 6)
    # the paper's claim is about Table I's models acting greedily: rows of another action rule
    # (MODEL+no-undo, fusion eval --rule) are shown in the tables, not judged here
    trained = [k for k in a.scores if k[0] in ARCHITECTURES and k[1] == "all"]
    claim = f"More than half of the episodes end within {WITHIN_M * 100:.0f} cm (Fig. 6)"
    criterion = "every trained model (all sensors): share within 10 cm above 0.5"
    if trained:
        shares = {k[0]: a.estimate(k, "within_10cm") for k in sorted(trained)}
        add(
            claim,
            criterion,
            all_of({m: verdict_above(iv, 0.5) for m, iv in shares.items()}),
            ", ".join(f"{m} {iv.fmt('.0f', 100, '%')}" for m, iv in shares.items()),
        )
    else:
        add(claim, criterion, "not measured", "no trained model evaluated with all sensors")
    return claims


def _combine(a: Analysis, f: Callable[[Callable[[Key], Any]], Any]) -> Interval:
    """``f`` of the models' IQM returns: its point from the points, its interval from the same
    function of each replicate (every model's replicates share the start draw)."""
    points = {k: a.replicates(k, STAT)[0] for k in a.scores}
    point = float(f(lambda k: points[k]))
    reps = f(lambda k: a.replicates(k, STAT)[1])
    return interval(point, np.asarray(reps))
