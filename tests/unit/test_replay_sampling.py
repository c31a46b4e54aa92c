"""Sampling alone: uniformity, the min-size gate, the samples-per-insert limiter, bad settings."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError

from fusionrl.core.config import ReplayConfig
from fusionrl.core.wire import Header, Transitions
from fusionrl.replay.sampling import Admission, RateLimiter, UniformSampler
from fusionrl.replay.table import Table


def test_uniform_sampler_covers_every_offset_evenly() -> None:
    size, n = 50, 200_000
    counts = np.bincount(UniformSampler(seed=1).offsets(size, n), minlength=size)
    assert counts.shape == (size,)
    expected = n / size
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 49 degrees of freedom: the 99.9th percentile of chi-square is about 85.
    assert chi2 < 85.0


def test_uniform_sampler_is_seeded_and_in_range() -> None:
    a = UniformSampler(seed=3).offsets(7, 1000)
    b = UniformSampler(seed=3).offsets(7, 1000)
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0 and a.max() <= 6


def test_uniform_sampler_refuses_an_empty_table() -> None:
    with pytest.raises(ValueError, match="empty"):
        UniformSampler().offsets(0, 1)


def test_min_size_gate() -> None:
    lim = RateLimiter(min_size_to_sample=100)
    verdict = lim.check(size=99, n=32)
    assert not verdict.ok and verdict.reason == "not_ready"
    assert verdict.detail == "size 99 < min_size_to_sample 100"
    assert lim.check(size=100, n=10_000).ok


def test_samples_per_insert_paces_sampling() -> None:
    lim = RateLimiter(min_size_to_sample=100, samples_per_insert=4.0, tolerance=64)
    lim.on_insert(100)
    assert lim.check(size=100, n=64).ok  # the tolerance is the initial allowance
    lim.on_sample(64)
    verdict = lim.check(size=100, n=32)
    assert not verdict.ok and verdict.reason == "rate_limited"
    assert "samples_per_insert 4.0" in verdict.detail
    assert lim.inserts_needed(32) == pytest.approx(8.0)
    lim.on_insert(8)  # 8 inserts x 4 samples each admit 32 more
    assert lim.check(size=108, n=32).ok
    assert lim.inserts_needed(32) == 0.0


def test_limiter_settings_that_could_refuse_forever_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"tolerance=2 must be >= max\(1, samples_per_insert=8\)"):
        RateLimiter(min_size_to_sample=10, samples_per_insert=8, tolerance=2)
    with pytest.raises(ValueError, match="min_size_to_sample=0"):
        RateLimiter(min_size_to_sample=0)


def test_config_rejects_deadlocking_settings_naming_the_values() -> None:
    with pytest.raises(ValidationError, match="min_size_to_sample=20 exceeds capacity=10"):
        ReplayConfig(capacity=10, min_size_to_sample=20)
    with pytest.raises(ValidationError, match=r"min_size_to_sample=6 exceeds half the capacity"):
        ReplayConfig(capacity=10, min_size_to_sample=6)
    with pytest.raises(ValidationError, match="samples_per_insert_tolerance=4.0 is below"):
        ReplayConfig(samples_per_insert=8, samples_per_insert_tolerance=4)
    ok = ReplayConfig(
        capacity=10, min_size_to_sample=4, samples_per_insert=8, samples_per_insert_tolerance=8
    )
    assert ok.obs_rows == 12


def _table(**kw: object) -> Table:
    return Table(ReplayConfig(**{"capacity": 1000, "min_size_to_sample": 10, **kw}))


def _header(sender: str, seq: int, n: int = 4, epoch: int = 7) -> Header:
    return Header(kind=1, sender=sender, seq=seq, count=n, sensors=3, beams=128, epoch=epoch)


def test_table_counts_lost_duplicate_late_and_restarted_batches() -> None:
    table = _table()
    for seq in (0, 1, 4, 4, 3, 5):  # 2 and 3 missing, 4 repeated, 3 arrives late
        table.insert(_header("a", seq), Transitions.empty(4))
    track = table.senders["a"]
    assert (track.lost_batches, track.duplicate_batches, track.late_batches) == (1, 1, 1)
    assert table.counters.rejects == {"duplicate": 1}
    assert table.storage.size == 5 * 4
    table.insert(_header("a", 0, epoch=8), Transitions.empty(4))  # the actor process restarted
    assert (track.restarts, track.lost_batches) == (1, 1)
    table.insert(_header("a", 1, epoch=8), Transitions.empty(4))
    assert track.lost_batches == 1


def test_a_waiting_sample_is_served_when_inserts_arrive_and_refused_otherwise() -> None:
    table = _table()
    refused = table.sample(8, wait_s=0.05)
    assert isinstance(refused, Admission) and refused.reason == "not_ready"
    assert table.counters.refused_queries == {"not_ready": 1}

    def feed() -> None:
        time.sleep(0.1)
        table.insert(_header("a", 0, 16), Transitions.empty(16))

    feeder = threading.Thread(target=feed)
    feeder.start()
    t0 = time.monotonic()
    got = table.sample(8, wait_s=5.0)
    feeder.join()
    assert isinstance(got, Transitions) and len(got) == 8
    assert time.monotonic() - t0 < 2.0
    assert table.counters.sampled_transitions == 8


def test_table_rate_limited_reply_names_the_ratio() -> None:
    table = _table(samples_per_insert=1.0, samples_per_insert_tolerance=8)
    table.insert(_header("a", 0, 10), Transitions.empty(10))
    assert isinstance(table.sample(8, wait_s=0.0), Transitions)
    refused = table.sample(8, wait_s=0.05)
    assert isinstance(refused, Admission) and refused.reason == "rate_limited"
    assert "samples_per_insert 1.0" in refused.detail
