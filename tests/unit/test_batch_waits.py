"""The learner's own measure of how long it waited for a minibatch
(``learner/longest_batch_wait_s``, docs/stats.md): a wait of several timed-out ``sample``
calls is one wait; the replay's warm-up before the first batch is not counted."""

from __future__ import annotations

import pytest

from fusionrl.learner.learner import BatchWaits


def test_nothing_before_the_first_batch() -> None:
    waits = BatchWaits()
    assert waits.longest_s is None
    waits.add(2.0, got=False)
    waits.add(2.0, got=False)
    assert waits.longest_s is None  # the warm-up
    waits.add(0.5, got=True)
    assert waits.longest_s == 0.0


def test_timeouts_in_a_row_are_one_wait() -> None:
    waits = BatchWaits()
    waits.add(0.1, got=True)
    waits.add(0.01, got=True)
    for _ in range(4):
        waits.add(2.0, got=False)
    waits.add(0.5, got=True)
    assert waits.longest_s == pytest.approx(8.5)
    waits.add(0.2, got=True)  # a short one after does not lower it
    assert waits.longest_s == pytest.approx(8.5)


def test_the_open_wait_counts() -> None:
    waits = BatchWaits()
    waits.add(0.1, got=True)
    waits.add(1.0, got=True)
    assert waits.longest_s == pytest.approx(1.0)
    for _ in range(6):
        waits.add(2.0, got=False)
    assert waits.longest_s == pytest.approx(12.0)  # still waiting: a stall shows while it lasts
