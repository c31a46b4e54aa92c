"""n-step returns in the actor (fusionrl/actors/nstep.py): returns, bootstrap steps and
episode cuts."""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.actors.nstep import NStepReturns
from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, decode, encode

G = 0.9


def step(t: int, rewards: list[float], *, term=None, trunc=None) -> Transitions:
    """One vector step of K arenas at time t: arena i's obs encodes (i, t), its s' (i, t+1)."""
    k = len(rewards)
    b = Transitions.empty(k)
    for i in range(k):
        b.scans_mm[i] = 1000 * i + t
        b.next_scans_mm[i] = 1000 * i + t + 1
    b.reward[:] = rewards
    b.action[:] = t % 7
    b.episode_step[:] = t
    b.terminated[:] = term if term is not None else False
    b.truncated[:] = trunc if trunc is not None else False
    return b


def by_arena_and_step(rows: list[Transitions]) -> dict[tuple[int, int], tuple[float, int, int]]:
    """(arena, step) -> (return, k, time of s') of every emitted row."""
    out = {}
    for b in rows:
        for j in range(len(b)):
            arena, t = divmod(int(b.scans_mm[j, 0, 0]), 1000)
            out[(arena, t)] = (
                float(b.reward[j]),
                int(b.bootstrap_steps[j]),
                int(b.next_scans_mm[j, 0, 0]) % 1000,
            )
    return out


def test_one_step_is_the_identity() -> None:
    acc = NStepReturns(2, n=1, gamma=G)
    b = step(0, [-0.5, -0.25])
    assert acc.push(b) is b
    assert acc.flush() is None


def test_three_step_returns_in_the_middle_of_an_episode() -> None:
    acc = NStepReturns(1, n=3, gamma=G)
    r = [-0.1, -0.2, -0.3, -0.4]
    assert acc.push(step(0, [r[0]])) is None
    assert acc.push(step(1, [r[1]])) is None
    out = acc.push(step(2, [r[2]]))
    assert out is not None and len(out) == 1
    assert out.reward[0] == pytest.approx(r[0] + G * r[1] + G * G * r[2])
    assert out.bootstrap_steps[0] == 3
    assert out.scans_mm[0, 0, 0] == 0 and out.next_scans_mm[0, 0, 0] == 3  # s_0 -> s_3
    assert not out.terminated[0] and not out.truncated[0]
    out = acc.push(step(3, [r[3]]))
    assert out.reward[0] == pytest.approx(r[1] + G * r[2] + G * G * r[3])
    assert out.action[0] == 1  # the action of s_1, not of the step that completed it


def test_a_grip_cuts_every_pending_return_without_bootstrap() -> None:
    acc = NStepReturns(1, n=3, gamma=G)
    acc.push(step(0, [-0.1]))
    acc.push(step(1, [-0.2]))  # nothing complete yet
    acc.push(step(2, [-0.3]))  # s_0's 3-step return
    out = acc.push(step(3, [-0.01], term=[True]))  # success at step 3
    got = by_arena_and_step([out])
    assert set(got) == {(0, 1), (0, 2), (0, 3)}
    assert got[(0, 1)] == pytest.approx((-0.2 + G * -0.3 + G * G * -0.01, 3, 4))
    assert got[(0, 2)] == pytest.approx((-0.3 + G * -0.01, 2, 4))
    assert got[(0, 3)] == pytest.approx((-0.01, 1, 4))
    assert out.terminated.all() and not out.truncated.any()
    assert acc.pending() == 0


def test_the_time_limit_bootstraps_with_the_steps_left() -> None:
    acc = NStepReturns(1, n=5, gamma=G)
    acc.push(step(0, [-0.1]))
    out = acc.push(step(1, [-0.2], trunc=[True]))
    got = by_arena_and_step([out])
    assert got[(0, 0)] == pytest.approx((-0.1 + G * -0.2, 2, 2))
    assert got[(0, 1)] == pytest.approx((-0.2, 1, 2))
    assert out.truncated.all() and not out.terminated.any()


def test_arenas_keep_their_own_sequences() -> None:
    acc = NStepReturns(2, n=2, gamma=G)
    rows = [acc.push(step(0, [-1.0, -0.5]))]
    rows.append(acc.push(step(1, [-1.0, -0.5], term=[False, True])))  # arena 1 grips
    rows.append(acc.push(step(2, [-1.0, -0.25])))
    got = by_arena_and_step([r for r in rows if r is not None])
    assert got[(0, 0)] == pytest.approx((-1.0 + G * -1.0, 2, 2))
    assert got[(1, 0)] == pytest.approx((-0.5 + G * -0.5, 2, 2))
    assert got[(1, 1)] == pytest.approx((-0.5, 1, 2))
    assert got[(0, 1)] == pytest.approx((-1.0 + G * -1.0, 2, 3))
    assert (1, 2) not in got  # arena 1's new episode has one step pending


def test_flush_loses_nothing_and_the_wire_carries_k() -> None:
    acc = NStepReturns(2, n=4, gamma=G)
    for t in range(3):
        assert acc.push(step(t, [-0.1, -0.2])) is None
    assert acc.pending() == 6
    rest = acc.flush()
    assert rest is not None and len(rest) == 6 and acc.pending() == 0
    got = by_arena_and_step([rest])
    assert got[(0, 0)] == pytest.approx((-0.1 * (1 + G + G * G), 3, 3))
    assert got[(1, 2)] == pytest.approx((-0.2, 1, 3))
    _, back = decode(encode(rest, kind=KIND_EXPERIENCE, sender="a", seq=0))
    assert back.bootstrap_steps.tolist() == rest.bootstrap_steps.tolist()
    np.testing.assert_array_equal(back.reward, rest.reward)


def test_bad_arguments_fail_naming_them() -> None:
    with pytest.raises(ValueError, match="n:"):
        NStepReturns(1, n=0, gamma=G)
    with pytest.raises(ValueError, match="gamma"):
        NStepReturns(1, n=2, gamma=1.5)
    with pytest.raises(ValueError, match="one per arena"):
        NStepReturns(2, n=2, gamma=G).push(step(0, [-0.1]))


def test_the_learner_discounts_each_transition_by_gamma_to_its_k() -> None:
    from fusionrl.learner.rules import Batch, DQNConfig, double_dqn_target

    acc = NStepReturns(1, n=3, gamma=G)
    rows = [acc.push(step(t, [-0.1])) for t in range(3)]
    rows.append(acc.flush())
    t = Transitions.concat([r for r in rows if r is not None])
    assert sorted(t.bootstrap_steps.tolist()) == [1, 2, 3]
    batch = Batch.from_transitions(t, gamma=G)
    assert batch.discount is not None
    np.testing.assert_allclose(batch.discount.numpy(), G ** t.bootstrap_steps.astype(float))
    # y = R + gamma^k V(s'): with V = 1 everywhere the target is R + gamma^k
    import torch

    v = torch.ones(len(t), 7)
    y = double_dqn_target(
        v, v, batch.reward, batch.terminated, DQNConfig(gamma=G).gamma, discount=batch.discount
    )
    np.testing.assert_allclose(y.numpy(), t.reward + G**t.bootstrap_steps, rtol=1e-6)
    # one-step batches keep the scalar gamma (the paper's Eq. 2 exactly)
    assert Batch.from_transitions(step(0, [-0.1]), gamma=G).discount is None
