"""The arena's 180-degree symmetry (``learner.corner_swap_p``): a half turn about the centre
swaps what corner 1 and corner 2 see and changes nothing else a policy or a loss reads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionrl.arena import VectorArena, world
from fusionrl.arena.vector_backend import VectorBackend
from fusionrl.core.config import LearnerConfig
from fusionrl.learner.pretrain import pretrain_bearing, privileged_states
from fusionrl.learner.rules import Batch, swap_corners
from fusionrl.learner.step import Learner


def _half_turn(poses: np.ndarray) -> np.ndarray:
    out = poses.copy()
    out[:, :2] *= -1
    if out.shape[1] > 2:
        out[:, 2] = world.wrap_angle(out[:, 2] + np.pi)
    return out


def test_a_half_turn_of_the_arena_swaps_the_corner_scans_and_keeps_the_rest() -> None:
    env = VectorArena(64, seed=5)
    try:
        env.reset(seed=5)
        robot, can = env.poses()
    finally:
        env.close()
    backend = VectorBackend()
    try:
        scans = backend.scan(robot, can)
        turned = backend.scan(_half_turn(robot), _half_turn(can))
    finally:
        backend.close()
    np.testing.assert_allclose(turned[:, 0], scans[:, 0], atol=1e-4)  # the robot's lidar
    np.testing.assert_allclose(turned[:, 1], scans[:, 2], atol=1e-4)  # corner 1 <- corner 2
    np.testing.assert_allclose(turned[:, 2], scans[:, 1], atol=1e-4)
    assert not np.allclose(scans[:, 1], scans[:, 2], atol=1e-2)  # the swap is not a no-op
    np.testing.assert_allclose(  # the can where it was, seen from the robot
        world.can_in_robot_frame(_half_turn(robot), _half_turn(can)),
        world.can_in_robot_frame(robot, can),
        atol=1e-9,
    )


def test_swap_corners_exchanges_sensors_1_and_2_on_the_chosen_rows_only() -> None:
    x = torch.arange(4 * 3 * 2, dtype=torch.float32).view(4, 3, 2)
    rows = torch.tensor([True, False, True, False])
    y = swap_corners(x, rows)
    assert torch.equal(y[rows][:, 0], x[rows][:, 0])
    assert torch.equal(y[rows][:, 1], x[rows][:, 2])
    assert torch.equal(y[rows][:, 2], x[rows][:, 1])
    assert torch.equal(y[~rows], x[~rows])
    flags = torch.tensor([[True, True, False]] * 4)
    assert swap_corners(flags, rows)[0].tolist() == [True, False, True]
    assert torch.equal(x, torch.arange(24, dtype=torch.float32).view(4, 3, 2))  # untouched
    with pytest.raises(ValueError, match="swap_corners"):
        swap_corners(x[:, :2], rows)


def _batch(n: int) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(
        scans=torch.rand(n, 3, 128, generator=g) * 3,
        present=torch.tensor([[True, True, False]] * n),
        action=torch.zeros(n, dtype=torch.int64),
        reward=torch.zeros(n),
        next_scans=torch.rand(n, 3, 128, generator=g) * 3,
        next_present=torch.tensor([[True, False, True]] * n),
        terminated=torch.zeros(n, dtype=torch.bool),
        truncated=torch.zeros(n, dtype=torch.bool),
        can_robot=torch.rand(n, 2, generator=g),
    )


def test_the_batch_swaps_s_and_s_prime_on_the_same_rows_and_keeps_the_view() -> None:
    b = _batch(8)
    rows = torch.tensor([True, False] * 4)
    s = b.corners_swapped(rows)
    assert torch.equal(s.scans[:, 1][rows], b.scans[:, 2][rows])
    assert torch.equal(s.next_scans[:, 1][rows], b.next_scans[:, 2][rows])
    assert s.present[rows].tolist() == [[True, False, True]] * 4
    assert s.next_present[rows].tolist() == [[True, True, False]] * 4
    assert torch.equal(s.scans[~rows], b.scans[~rows])
    assert s.can_robot is b.can_robot and s.action is b.action


def test_the_learner_swaps_about_its_share_of_rows_and_none_when_off() -> None:
    off = Learner(LearnerConfig(), seed=1)
    assert off.swap_rows(1000) is None
    on = Learner(LearnerConfig(corner_swap_p=0.5), seed=1)
    rows = on.swap_rows(4000)
    assert rows is not None and 0.45 < float(rows.float().mean()) < 0.55
    again = Learner(LearnerConfig(corner_swap_p=0.5), seed=1).swap_rows(4000)
    assert again is not None and torch.equal(rows, again)  # seeded: a run repeats


def test_the_bearing_pretraining_learns_under_the_swap() -> None:
    cfg = LearnerConfig(architecture="late-acc", aux_weight=1.0, corner_swap_p=0.5)
    learner = Learner(cfg, seed=0)
    got = pretrain_bearing(
        learner, privileged_states(2048, seed=3), updates=150, batch_size=128, lr=1e-3
    )
    assert got["side_acc"] > 0.6  # above chance: the swapped rows still teach the side
    assert np.isfinite(got["loss"])


def test_the_pretraining_threads_apply_while_it_runs_and_are_restored_after() -> None:
    before = torch.get_num_threads()
    seen: list[int] = []
    cfg = LearnerConfig(architecture="single", aux_weight=1.0, pretrain_threads=2)
    learner = Learner(cfg, seed=0)
    pretrain_bearing(
        learner,
        privileged_states(256, seed=1),
        updates=500,
        batch_size=16,
        lr=1e-3,
        progress=lambda step, m: seen.append(torch.get_num_threads()),
    )
    assert seen == [2]
    assert torch.get_num_threads() == before
