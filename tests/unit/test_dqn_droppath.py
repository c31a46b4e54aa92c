"""Sensor dropout in double DQN (``learner.dqn_droppath_p``): a corner lost for the whole
transition (s and s' alike), the robot's lidar never, from the learner's own seeded stream, so a
run without it trains exactly as before."""

from __future__ import annotations

import pytest
import torch

from fusionrl.core.config import LearnerConfig
from fusionrl.learner.bench import synthetic_batch
from fusionrl.learner.step import Learner

CPU = torch.device("cpu")


def test_a_dropped_corner_is_gone_from_s_and_s_prime_alike() -> None:
    batch = synthetic_batch(8, CPU)
    keep = torch.ones(8, 3, dtype=torch.bool)
    keep[2, 1] = keep[5, 2] = False
    out = batch.sensors_dropped(keep)
    assert not out.present[2, 1] and not out.next_present[2, 1]
    assert not out.present[5, 2] and not out.next_present[5, 2]
    assert int(out.present.sum()) == 8 * 3 - 2 and int(out.next_present.sum()) == 8 * 3 - 2
    assert torch.equal(out.scans, batch.scans)  # the flags go, as DropPath's do
    assert bool(batch.present.all())  # the batch itself untouched
    with pytest.raises(ValueError, match="keep must be"):
        batch.sensors_dropped(torch.ones(8, 2, dtype=torch.bool))


def test_the_drop_rate_and_the_robots_lidar() -> None:
    learner = Learner(
        LearnerConfig(architecture="late-acc", batch_size=32, dqn_droppath_p=0.5, seed=3),
        device=CPU,
    )
    keep = learner.kept_sensors(20_000)
    assert keep is not None and bool(keep[:, 0].all())
    assert keep[:, 1:].float().mean().item() == pytest.approx(0.5, abs=0.02)
    off = Learner(LearnerConfig(architecture="late-acc", batch_size=32, seed=3), device=CPU)
    assert off.kept_sensors(10) is None


def _trained(architecture: str, steps: int, **settings: float) -> list[torch.Tensor]:
    """The online network's parameters after ``steps`` updates on one fixed batch."""
    batch = synthetic_batch(16, CPU)
    cfg = LearnerConfig(architecture=architecture, batch_size=16, seed=1, **settings)
    learner = Learner(cfg, device=CPU)
    for _ in range(steps):
        learner.step(batch)
    return list(learner.state.online.parameters())


def test_off_trains_bit_for_bit_as_before() -> None:
    plain, off = _trained("single", 5), _trained("single", 5, dqn_droppath_p=0.0)
    for pa, pb in zip(plain, off, strict=True):
        assert torch.equal(pa, pb)


def test_on_it_changes_what_is_learned() -> None:
    plain, on = _trained("late-acc", 3), _trained("late-acc", 3, dqn_droppath_p=0.5)
    assert any(not torch.equal(pa, pb) for pa, pb in zip(plain, on, strict=True))
