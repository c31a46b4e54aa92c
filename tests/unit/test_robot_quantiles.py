"""fusionrl.robot.quantiles: the percentile summary the plant's records and the tick traces
share."""

from __future__ import annotations

import pytest

from fusionrl.robot.quantiles import quantile_summary


def test_the_summary_gives_the_asked_quantiles_the_max_and_the_count():
    got = quantile_summary(float(i) for i in range(101))
    assert got == {"p50": 50.0, "p99": 99.0, "max": 100.0, "n": 101}
    got = quantile_summary([1.0, 3.0], (0.5, 0.9, 0.99))
    assert got["p50"] == pytest.approx(2.0)
    assert got["p90"] == pytest.approx(2.8)
    assert list(got) == ["p50", "p90", "p99", "max", "n"]


def test_an_empty_set_has_the_same_keys_and_no_figures():
    assert quantile_summary([]) == {"p50": None, "p99": None, "max": None, "n": 0}
    assert quantile_summary([], (0.5, 0.9)) == {"p50": None, "p90": None, "max": None, "n": 0}
