"""Sampling alone: uniformity, the min-size gate, the samples-per-insert limiter, bad settings."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from fusion.config import ReplayConfig
from replay.sampling import RateLimiter, UniformSampler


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
