"""The paper's claims (Sec. V-B, V-C), each checked on the evaluation records against a
criterion fixed in advance."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from actors.evaluation import WITHIN_M, EvalResult
from app.report.load import Key

__all__ = ["check_claims"]


def check_claims(evals: dict[Key, EvalResult]) -> list[dict[str, str]]:
    """The paper's claims (Sec. V-B, V-C), each with a fixed criterion stated up front, the
    verdict on these evaluations and the numbers behind it. Criteria are on median returns
    (the paper compares box plots) and never tuned to the results."""
    med = {k: v.summary()["median_return"] for k, v in evals.items()}
    iqr = {k: v.summary()["iqr_return"] for k, v in evals.items()}

    def m(model: str, sensors: str = "all") -> float | None:
        return med.get((model, sensors))

    claims: list[dict[str, str]] = []

    def add(claim: str, criterion: str, verdict: bool | None, detail: str) -> None:
        text = "not measured" if verdict is None else ("holds" if verdict else "does not hold")
        claims.append({"claim": claim, "criterion": criterion, "verdict": text, "detail": detail})

    fused = ("early-small", "early-large", "late-concat", "late-conv", "late-acc")
    fused_m: dict[str, float] = {a: med[(a, "all")] for a in fused if (a, "all") in med}
    single = m("single")
    add(
        "Fused models beat single (Fig. 4)",
        "every fused model's median return (all sensors) above single's",
        None if single is None or not fused_m else all(v > single for v in fused_m.values()),
        _fmt({"single": single, **fused_m}),
    )
    early = [v for a, v in fused_m.items() if a.startswith("early")]
    late = [v for a, v in fused_m.items() if a.startswith("late")]
    gap = None if single is None or not fused_m else float(np.mean(list(fused_m.values()))) - single
    diff = None if not early or not late else abs(float(np.mean(early)) - float(np.mean(late)))
    add(
        "Early and late fusion are close (Fig. 4)",
        "abs(mean early median - mean late median) below half the fused-minus-single gap",
        None if diff is None or gap is None else diff < abs(gap) / 2,
        _fmt({"abs(early - late)": diff, "fused - single": gap}),
    )
    big = [fused_m[a] for a in ("early-large", "late-concat") if a in fused_m]
    small = [fused_m[a] for a in ("early-small", "late-conv", "late-acc") if a in fused_m]
    add(
        "The bigger models are slightly better (Fig. 4)",
        "mean median of early-large and late-concat above that of the smaller fused models",
        None if not big or not small else float(np.mean(big)) > float(np.mean(small)),
        _fmt({"big": _mean(big), "small": _mean(small)}),
    )
    la_r, rnd = m("late-acc", "robot"), m("random")
    add(
        "late-acc with the robot's sensor alone does worse than random (Fig. 5)",
        "median return of late-acc (robot) below random's",
        None if la_r is None or rnd is None else la_r < rnd,
        _fmt({"late-acc robot": la_r, "random": rnd}),
    )
    dp_r, dp_a, la_a = m("acc-dp", "robot"), m("acc-dp"), m("late-acc")
    single_iqr = iqr.get(("single", "all"))
    add(
        "acc-dp with the robot's sensor alone is on par with single (Fig. 5)",
        "medians differ by at most a quarter of single's IQR",
        _within_quarter_iqr(dp_r, single, single_iqr),
        _fmt({"acc-dp robot": dp_r, "single": single, "single IQR": single_iqr}),
    )
    la_iqr = iqr.get(("late-acc", "all"))
    add(
        "acc-dp with all sensors is close to late-acc (Fig. 5)",
        "medians differ by at most a quarter of late-acc's IQR",
        _within_quarter_iqr(dp_a, la_a, la_iqr),
        _fmt({"acc-dp": dp_a, "late-acc": la_a, "late-acc IQR": la_iqr}),
    )
    within = {
        f"{k[0]} ({k[1]})": v.summary()["within_10cm"]
        for k, v in evals.items()
        if k[0] != "random" and k[1] == "all"
    }
    add(
        f"More than half of the episodes end within {WITHIN_M * 100:.0f} cm (Fig. 6)",
        "every trained model (all sensors): share within 10 cm above 0.5",
        None if not within else all(v > 0.5 for v in within.values()),
        _fmt(within),
    )
    return claims


def _within_quarter_iqr(a: float | None, b: float | None, iqr: float | None) -> bool | None:
    """Whether two medians are "on par": at most a quarter of the reference's IQR apart (None
    when a figure is missing)."""
    if a is None or b is None or iqr is None:
        return None
    return abs(a - b) <= 0.25 * iqr


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def _fmt(values: Mapping[str, float | None]) -> str:
    return ", ".join(f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in values.items())
