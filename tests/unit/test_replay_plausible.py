"""Values that passed the wire schema but no arena can produce are refused with their own
reason and counted (fusionrl/replay/plausible.py, docs/replay.md): an absurd reward (3e38 passes the
schema), a return beyond -k..0, a step past the time limit, both end flags at once."""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.actors.nstep import NStepReturns
from fusionrl.arena import world
from fusionrl.core.config import ReplayConfig, Settings
from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, WireError, encode
from fusionrl.replay.plausible import Plausibility
from fusionrl.replay.service import ServiceState, _ingest
from fusionrl.replay.table import Table

CHECK = Plausibility(reward_min_per_step=-1.0, reward_max_per_step=0.0, max_episode_steps=100)


def batch(n: int = 4, *, reward: float = -0.5, k: int = 1, step: int = 0) -> Transitions:
    t = Transitions.empty(n)
    t.reward[:] = reward
    t.bootstrap_steps[:] = k
    t.episode_step[:] = step
    return t


def test_the_configured_range_is_the_arenas() -> None:
    cfg = ReplayConfig()
    assert cfg.reward_min_per_step == world.COLLISION_REWARD == world.FAILED_GRIP_REWARD
    far, at_spot = world.distance_rewards(np.array([world.MAX_DISTANCE_M * 2, 0.0]))
    assert (far, at_spot) == (cfg.reward_min_per_step, cfg.reward_max_per_step)
    assert Settings().arena.max_episode_steps == world.MAX_EPISODE_STEPS


def test_the_worst_n_step_return_the_actor_can_emit_is_accepted() -> None:
    returns = NStepReturns(1, n=3, gamma=1.0)  # gamma 1: the bound -k is reached exactly
    out = None
    for _ in range(3):
        step = batch(1, reward=-1.0)
        out = returns.push(step)
    assert out is not None and float(out.reward[0]) == -3.0 and int(out.bootstrap_steps[0]) == 3
    CHECK.check(out)
    CHECK.check(batch(reward=0.0, k=1))
    CHECK.check(batch(reward=-1.0, k=1, step=99))


@pytest.mark.parametrize(
    ("t", "reason"),
    [
        (batch(reward=3e38), "bad_reward_range"),
        (batch(reward=0.01), "bad_reward_range"),
        (batch(reward=-1.5, k=1), "bad_reward_range"),
        (batch(reward=-3.01, k=3), "bad_reward_range"),
        (batch(k=2, step=99), "bad_episode_step"),
        (batch(step=100), "bad_episode_step"),
    ],
)
def test_impossible_values_are_refused_with_their_reason(t: Transitions, reason: str) -> None:
    with pytest.raises(WireError) as err:
        CHECK.check(t)
    assert err.value.reason == reason


def test_both_end_flags_are_refused() -> None:
    t = batch()
    t.terminated[1] = t.truncated[1] = True
    with pytest.raises(WireError, match="bad_end_flags: terminated and truncated both set"):
        CHECK.check(t)


def test_the_service_counts_each_reason_and_stores_only_the_plausible() -> None:
    table = Table(ReplayConfig(capacity=1000, min_size_to_sample=10))
    state = ServiceState(table, CHECK)
    sent = [batch(reward=3e38), batch(k=2, step=99), batch(reward=-2.0, k=2, step=98)]
    for seq, t in enumerate(sent):
        _ingest(
            state, "fusion/t/experience/a", encode(t, kind=KIND_EXPERIENCE, sender="a", seq=seq)
        )
    assert table.counters.rejects == {"bad_reward_range": 1, "bad_episode_step": 1}
    assert table.counters.inserted_transitions == 4
    assert float(table.storage.gather(np.arange(4)).reward.max()) == -2.0


def test_a_range_that_refuses_everything_fails_at_start() -> None:
    with pytest.raises(ValueError, match="reward_min_per_step=0.5 exceeds reward_max_per_step"):
        ReplayConfig(reward_min_per_step=0.5)
