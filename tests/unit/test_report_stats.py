"""The report's statistics (fusionrl/app/report/stats.py, fusionrl/app/report/analysis.py): IQM, the
bootstrap over seeds and starts, the three-way verdicts at their thresholds."""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.app.report.analysis import Analysis, coverage
from fusionrl.app.report.stats import (
    STATISTICS,
    Bootstrap,
    Interval,
    all_of,
    iqm,
    stratified_starts,
    verdict_above,
    verdict_below,
    verdict_within,
)
from fusionrl.evaluation import EvalResult


def test_iqm_of_known_data() -> None:
    assert iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # cut 1, 2 and 7, 8: mean of 3..6
    assert iqm(np.array([0.0, 0.0, 0.0, 100.0])) == 0.0  # the outlier is in the top quarter
    assert iqm(np.arange(10.0)) == pytest.approx(4.5)  # floor(2.5) = 2 cut each side
    rows = np.array([[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0]])
    assert iqm(rows).tolist() == pytest.approx([2.5, 25.0])  # one IQM per row


def test_the_interval_of_a_mean_covers_the_true_mean_about_95_percent_of_the_time() -> None:
    rng = np.random.default_rng(1)
    _, mean = STATISTICS["success_rate"]
    covered = 0
    trials = 200
    for t in range(trials):
        scores = rng.normal(3.0, 2.0, (1, 60))
        iv = Bootstrap(np.zeros(60), n_boot=400, seed=t).estimate("m", scores, mean)
        covered += iv.lo <= 3.0 <= iv.hi
        assert iv.lo <= iv.point <= iv.hi
    # percentile intervals of a mean of 60 run a little narrow: 90-98% of 200 trials
    assert 0.90 * trials <= covered <= 0.98 * trials


def test_seeds_widen_the_interval_and_one_seed_leaves_only_the_starts() -> None:
    rng = np.random.default_rng(2)
    starts = rng.normal(0.0, 1.0, 100)
    _, mean = STATISTICS["success_rate"]
    one = Bootstrap(np.zeros(100), seed=0).estimate("a", starts[None], mean)
    # five seeds, each the same starts shifted by its own offset (seed-to-seed spread 3)
    five = starts[None] + np.array([-6.0, -3.0, 0.0, 3.0, 6.0])[:, None]
    wide = Bootstrap(np.zeros(100), seed=0).estimate("a", five, mean)
    assert wide.point == pytest.approx(one.point)
    assert (wide.hi - wide.lo) > 3 * (one.hi - one.lo)


def test_a_stratified_draw_keeps_every_strata_count() -> None:
    strata = np.array(["seen"] * 3 + ["behind"] * 7)
    idx = stratified_starts(strata, 50, np.random.default_rng(0))
    assert idx.shape == (50, 10)
    assert np.all(strata[idx] == strata)  # each position drawn from its own stratum
    assert len(np.unique(idx[:, :3])) == 3  # and the draw varies within it


def test_differences_are_paired_on_the_starts() -> None:
    rng = np.random.default_rng(3)
    base = rng.normal(-20.0, 10.0, (1, 40))

    def record(returns: np.ndarray) -> EvalResult:
        n = returns.shape[1]
        return EvalResult(
            returns=returns[0],
            successes=np.zeros(n, bool),
            final_distances=np.ones(n),
            lengths=np.full(n, 100),
        )

    analysis = Analysis(
        {("single", "all"): {0: record(base)}, ("late-acc", "all"): {0: record(base + 1.0)}},
        n_boot=300,
    )
    d = analysis.difference(("late-acc", "all"), ("single", "all"), "iqm_return")
    # the starts' own spread (sd 10) cancels: the difference is 1 in every replicate
    assert (d.point, d.lo, d.hi) == pytest.approx((1.0, 1.0, 1.0))
    alone = analysis.estimate(("single", "all"), "iqm_return")
    assert alone.hi - alone.lo > 2.0


def test_verdicts_at_their_thresholds() -> None:
    assert verdict_above(Interval(1.0, 0.01, 2.0), 0.0) == "holds"
    assert verdict_above(Interval(1.0, 0.0, 2.0), 0.0) == "undecided"  # touches the threshold
    assert verdict_above(Interval(-1.0, -2.0, 0.0), 0.0) == "does not hold"
    assert verdict_above(Interval(0.0, 0.0, 0.0), 0.0) == "does not hold"  # equal is not above
    assert verdict_above(Interval(0.6, 0.49, 0.7), 0.5) == "undecided"
    assert verdict_below(Interval(-1.0, -2.0, -0.01), 0.0) == "holds"
    assert verdict_below(Interval(-1.0, -2.0, 0.0), 0.0) == "undecided"
    assert verdict_below(Interval(0.0, 0.0, 1.0), 0.0) == "does not hold"
    assert verdict_within(Interval(0.0, -1.0, 1.0), 1.0) == "holds"  # the margin is inside
    assert verdict_within(Interval(0.0, -1.01, 0.5), 1.0) == "undecided"
    assert verdict_within(Interval(1.5, 1.01, 2.0), 1.0) == "does not hold"
    assert verdict_within(Interval(-2.0, -3.0, -1.01), 1.0) == "does not hold"
    assert all_of(["holds", "holds"]) == "holds"
    assert all_of(["holds", "undecided"]) == "undecided"
    assert all_of(["undecided", "does not hold"]) == "does not hold"
    assert all_of([]) == "not measured"


def test_coverage_says_what_a_partial_sweep_lacks() -> None:
    n = 4
    rec = EvalResult(
        returns=np.zeros(n),
        successes=np.zeros(n, bool),
        final_distances=np.ones(n),
        lengths=np.full(n, 100),
    )
    sets = ("all", "robot+corner1", "robot+corner2", "robot")
    evals = {("late-acc", s): {0: rec, 1: rec} for s in sets}
    evals[("late-acc", "robot")] = {0: rec}
    evals[("single", "all")] = {None: rec}
    lines = {line.split(":")[0]: line for line in coverage(evals)}
    assert "2 of 5 seeds (0, 1)" in lines["late-acc"]
    assert "not every seed evaluated with sensors robot" in lines["late-acc"]
    assert "not recorded" in lines["single"] and "robot+corner1" in lines["single"]
    assert lines["early-small"] == "early-small: no evaluation"
    assert "random" in lines
