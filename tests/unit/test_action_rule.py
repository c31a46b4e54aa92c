"""The no-undo action rule: its undo table is the arena's own kinematics, and the choice excludes
exactly the move that undoes each row's last one (fusionrl.core.action_rule.choose,
fusionrl.core.spec.UNDOES)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionrl.arena import world
from fusionrl.core.action_rule import choose
from fusionrl.core.spec import ACTIONS, GRIP, NUM_ACTIONS, UNDOES


def test_each_move_and_its_undo_return_the_robot_to_its_pose() -> None:
    rng = np.random.default_rng(0)
    poses = np.column_stack(
        [rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50), rng.uniform(-np.pi, np.pi, 50)]
    )
    for a, undo in enumerate(UNDOES):
        moved = world.apply_actions(poses, np.full(50, a))
        if undo is None:
            assert a == GRIP  # only the grip has no undo, and it does not move
            np.testing.assert_allclose(moved, poses)
            continue
        assert not np.allclose(moved, poses), ACTIONS[a]
        back = world.apply_actions(moved, np.full(50, undo))
        np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-12)
        np.testing.assert_allclose(world.wrap_angle(back[:, 2] - poses[:, 2]), 0.0, atol=1e-12)
        assert UNDOES[undo] == a  # the pairs are symmetric


def test_no_undo_takes_the_best_move_that_does_not_undo_the_last() -> None:
    q = np.array(
        [
            [0.0, 0.0, 0.0, 0.0, 1.0, 0.9, -5.0],  # CW best; after CCW it is banned: CCW next
            [0.0, 0.0, 0.0, 0.0, 1.0, 0.9, -5.0],  # after CW: CW again (its undo, CCW, is not best)
            [2.0, 1.0, 0.0, 0.0, 0.0, 0.0, -5.0],  # F best, after B it is banned: B (second)
            [2.0, 1.0, 0.0, 0.0, 0.0, 0.0, -5.0],  # at the episode's start nothing is banned
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0],  # after a grip nothing is banned
        ]
    )
    last = np.array([5, 4, 1, -1, GRIP])
    assert choose(q, last, rule="no-undo").tolist() == [5, 4, 1, 0, GRIP]
    assert choose(q, last, rule="greedy").tolist() == [4, 4, 0, 0, GRIP]
    assert choose(q, None, rule="no-undo").tolist() == [4, 4, 0, 0, GRIP]
    # every action's undo is the one excluded, whatever the values
    for a in range(NUM_ACTIONS):
        qq = np.random.default_rng(a).normal(size=(200, NUM_ACTIONS))
        chosen = choose(qq, np.full(200, a), rule="no-undo")
        if UNDOES[a] is not None:
            assert not (chosen == UNDOES[a]).any()
            masked = qq.copy()
            masked[:, UNDOES[a]] = -np.inf
            np.testing.assert_array_equal(chosen, masked.argmax(axis=1))
        else:
            np.testing.assert_array_equal(chosen, qq.argmax(axis=1))


def test_bad_rule_or_shapes_are_named() -> None:
    q = np.zeros((2, NUM_ACTIONS))
    with pytest.raises(ValueError, match="action rule 'sticky'"):
        choose(q, None, rule="sticky")
    with pytest.raises(ValueError, match=r"need shape \(2,\)"):
        choose(q, np.zeros(3, int), rule="no-undo")


FORWARD, CW, CCW = ACTIONS.index("forward"), ACTIONS.index("rotate_cw"), ACTIONS.index("rotate_ccw")


def test_no_loop_bans_the_undo_of_the_last_move_carried_out_and_the_move_just_refused() -> None:
    q = np.tile(np.arange(NUM_ACTIONS, dtype=np.float64), (3, 1))  # grip (6) best, then ccw (5)
    q[:, GRIP] = -1.0
    last_moved = np.array([CW, -1, CW])  # rows 0 and 2 last turned clockwise
    refused = np.array([-1, CCW, FORWARD])  # row 1's turn anticlockwise was just blocked
    got = choose(q, last_moved, rule="no-loop", blocked=refused)
    # row 0: ccw undoes cw; row 1: ccw was refused; row 2: ccw undoes cw (forward refused too)
    assert got.tolist() == [CW, CW, CW]
    assert choose(q, last_moved, rule="no-undo").tolist() == [CW, CCW, CW]  # no refusal read
    with pytest.raises(ValueError, match=r"blocked actions: need shape \(3,\)"):
        choose(q, last_moved, rule="no-loop", blocked=np.zeros(2, int))


class _FixedQ(torch.nn.Module):
    """Pure logic: the same Q-values for every observation (forward best, then clockwise)."""

    def __init__(self) -> None:
        super().__init__()
        self.bias = torch.nn.Parameter(torch.zeros(NUM_ACTIONS))

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        q = torch.zeros(scans.shape[0], NUM_ACTIONS)
        q[:, FORWARD], q[:, CW] = 2.0, 1.0
        return q + self.bias


def test_the_no_loop_policy_does_not_repeat_a_blocked_move_and_remembers_what_happened() -> None:
    from fusionrl.models.policy import greedy

    obs = np.zeros((2, 3, 128), np.float32), np.ones((2, 3), bool)
    act = greedy(_FixedQ(), rule="no-loop")
    assert act(*obs).tolist() == [FORWARD, FORWARD]
    act.feedback(np.array([True, False]), np.array([False, False]))  # row 0's forward blocked
    assert act(*obs).tolist() == [CW, FORWARD]
    act.feedback(np.array([False, False]), np.array([False, False]))
    # row 0 turned clockwise and may go forward again (its pose changed); row 1 unaffected
    assert act(*obs).tolist() == [FORWARD, FORWARD]
    ruled = greedy(_FixedQ(), rule="no-undo")  # no feedback: blocked forever
    assert [ruled(*obs)[0] for _ in range(3)] == [FORWARD] * 3
