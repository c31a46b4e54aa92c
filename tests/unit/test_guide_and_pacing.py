"""Guided exploration (fusionrl/actors/guide.py) and acting paced to learning
(fusionrl/actors/actor.py)."""

from __future__ import annotations

import numpy as np
import pytest

from fusionrl.actors.guide import Guide
from fusionrl.actors.pacing import ExperienceBudget, share_of, shared_batch
from fusionrl.arena import VectorArena, world


def _spend_all(budget: ExperienceBudget, k: int = 1) -> int:
    taken = 0
    while budget.allows(k):
        budget.spend(k)
        taken += k
    return taken


def test_pacing_allows_warmup_then_a_fixed_ratio_per_update() -> None:
    assert ExperienceBudget(env_steps_per_update=None, warmup_env_steps=0).allows(10**9)
    budget = ExperienceBudget(env_steps_per_update=4.0, warmup_env_steps=1500)
    budget.advance(None)  # no weights yet: the warm-up only
    assert _spend_all(budget) == 1500
    budget.advance(0)  # first weights: the baseline
    assert _spend_all(budget) == 0
    budget.advance(250)  # then 4 env steps per update
    assert _spend_all(budget) == 1000
    budget.advance(-5)  # a new learner from 0: a new baseline, no credit taken back
    budget.advance(10)
    assert _spend_all(budget) == 40


def test_a_late_joiner_gets_no_burst_of_the_updates_before_it() -> None:
    """An actor whose first weights come at step 50,000 may take its warm-up, then 4 per update,
    not 1500 + 4 x 50,000 at once (a cumulative rule)."""
    budget = ExperienceBudget(env_steps_per_update=4.0, warmup_env_steps=1500)
    budget.advance(50_000)
    assert _spend_all(budget) == 1500
    budget.advance(50_010)
    assert _spend_all(budget) == 40


def test_one_actor_of_a_budget_for_two_takes_both_parts() -> None:
    """One actor alone of budget_actors = 2 takes what two would: the warm-up of two (3,000 >=
    the local preset's min_size_to_sample of 2,000) and 8 env steps per update, the ratio the
    replay's samples_per_insert is sized for. Capped at its own part, it stopped at 1,500, below
    the replay's minimum, and later gave half the inserts per update the replay waits for."""
    budget = ExperienceBudget(env_steps_per_update=4.0, warmup_env_steps=1500)
    budget.advance(None, share_of(2, 1))
    assert _spend_all(budget) == 3000
    budget.advance(0, share_of(2, 1))  # first weights, no update yet
    assert _spend_all(budget) == 0
    budget.advance(100, share_of(2, 1))
    assert _spend_all(budget) == 800
    # the warm-up is over: a second actor joining takes none of it back, and halves the rate
    budget.advance(200, share_of(2, 2))
    assert _spend_all(budget) == 400


def test_the_warm_up_follows_the_actor_count_until_the_first_update() -> None:
    """Two actors that start together, one seeing only itself for a moment: each ends with its
    own part of the warm-up, not the whole."""
    budget = ExperienceBudget(env_steps_per_update=4.0, warmup_env_steps=1500)
    budget.advance(None, share_of(2, 1))
    budget.spend(200)  # took 200 while alone
    budget.advance(None, share_of(2, 2))  # the other one is seen
    assert _spend_all(budget) == 1300


def test_forty_actors_share_the_budget_of_two() -> None:
    """budget_actors = 2 with 40 actors alive: the run's total per update is what 2 actors take,
    8 per update, not 40 x 4 = 160 (40 actors starved the learner under that rule)."""
    assert share_of(None, 40) == 1.0
    assert share_of(2, 2) == 1.0 and share_of(2, 1) == 2.0
    assert share_of(2, 40) == pytest.approx(0.05)
    budgets = [ExperienceBudget(env_steps_per_update=4.0, warmup_env_steps=1500) for _ in range(40)]
    share = share_of(2, 40)
    total = 0
    for b in budgets:
        b.advance(1000, share)  # baseline at the actors' first weights
        total += _spend_all(b)
    assert total == pytest.approx(2 * 1500, abs=40)  # the warm-up of 2 actors
    total = 0
    for b in budgets:
        b.advance(2000, share)
        total += _spend_all(b)
    assert total == pytest.approx(2 * 4.0 * 1000, abs=40)
    # Scaling down to 2 actors: their share is whole again, from then on.
    for b in budgets[:2]:
        b.advance(3000, share_of(2, 2))
    assert sum(_spend_all(b) for b in budgets[:2]) == pytest.approx(8000, abs=2)


def test_messages_shrink_with_the_share_so_the_run_holds_back_one_budget() -> None:
    assert shared_batch(256, 1.0) == shared_batch(256, share_of(2, 1)) == 256
    assert shared_batch(256, share_of(2, 40)) == 12  # 40 x 12 < 2 x 256 held back in all
    assert 16 * shared_batch(256, share_of(2, 16)) <= 2 * 256
    assert shared_batch(256, 1e-6) == 1


def test_no_guidance_leaves_every_action_alone() -> None:
    guide = Guide(4, episode_p=0.0, epsilon=0.1, until_updates=None, rng=np.random.default_rng(0))
    env = VectorArena(4, seed=1)
    env.reset(seed=1)
    guide.new_episodes(np.arange(4), *env.poses(), learner_step=0)
    actions = np.array([0, 1, 2, 3])
    assert guide.override(actions, env.poses()[0]) is actions
    assert not guide.enabled and guide.share() == 0.0


def test_guided_episodes_fetch_the_can_and_only_guided_rows_change() -> None:
    k = 16
    rng = np.random.default_rng(3)
    guide = Guide(k, episode_p=1.0, epsilon=0.0, until_updates=None, rng=rng)
    env = VectorArena(k, seed=3)
    env.reset(seed=3)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=0)
    guide.guided[::2] = False  # half of the arenas act as the policy says
    done = np.zeros(k, bool)
    success = np.zeros(k, bool)
    for _ in range(world.MAX_EPISODE_STEPS):
        policy_actions = np.full(k, world.BACKWARD)
        actions = guide.override(policy_actions, env.poses()[0])
        assert (actions[~guide.guided] == world.BACKWARD).all()
        _, _, term, trunc, info = env.step(actions)
        guide.observe(actions, info["collision"])
        success |= np.asarray(info["success"]) & ~done
        ended = np.asarray(term) | np.asarray(trunc)
        done |= ended
        guide.guided[ended] = False  # stop guiding an arena once its first episode ended
        if done.all():
            break
    # the scripted controller (true poses) fetches the can in the guided arenas
    assert success[1::2].mean() >= 0.85
    assert not success[::2].any()  # backing up forever never grips


def test_guidance_stops_after_its_last_update_and_counts_its_share() -> None:
    guide = Guide(8, episode_p=1.0, epsilon=0.1, until_updates=100, rng=np.random.default_rng(0))
    env = VectorArena(8, seed=0)
    env.reset(seed=0)
    guide.new_episodes(np.arange(8), *env.poses(), learner_step=50)
    assert guide.guided.all() and guide.share() == 1.0
    guide.new_episodes(np.arange(8), *env.poses(), learner_step=100)
    assert not guide.guided.any() and guide.share() == pytest.approx(0.5)
    with pytest.raises(ValueError, match="probability"):
        Guide(2, episode_p=1.5, epsilon=0.1, until_updates=None, rng=np.random.default_rng(0))


def test_a_hand_over_lets_the_policy_act_first_then_the_controller_fetches_the_can() -> None:
    k = 16
    guide = Guide(
        k,
        episode_p=1.0,
        epsilon=0.0,
        until_updates=None,
        rng=np.random.default_rng(5),
        handover_steps=30,
    )
    env = VectorArena(k, seed=5)
    env.reset(seed=5)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=0)
    at = guide.take_over_at.copy()
    assert ((at >= 0) & (at <= 30)).all() and len(set(at.tolist())) > 4  # drawn per episode
    done = np.zeros(k, bool)
    success = np.zeros(k, bool)
    for t in range(world.MAX_EPISODE_STEPS):
        policy_actions = np.full(k, world.BACKWARD)
        actions = guide.override(policy_actions, env.poses()[0])
        # before its hand-over an arena does what the policy says; from it on, the controller
        policy_rows = (t < at) & ~done
        assert (actions[policy_rows] == world.BACKWARD).all()
        assert guide.driving[(t >= at) & ~done].all() and not guide.driving[policy_rows].any()
        _, _, term, trunc, info = env.step(actions)
        guide.observe(actions, info["collision"])
        success |= np.asarray(info["success"]) & ~done
        ended = np.asarray(term) | np.asarray(trunc)
        done |= ended
        guide.guided[ended] = False
        if done.all():
            break
    # backed up for up to 30 steps (into a wall, often), the controller still fetches the can
    assert success.mean() >= 0.9  # 1.0 for seeds 5, 6, 7 with 64 arenas
    with pytest.raises(ValueError, match="handover"):
        Guide(
            2,
            episode_p=1.0,
            epsilon=0.1,
            until_updates=None,
            rng=np.random.default_rng(0),
            handover_steps=-1,
        )


def test_a_rescue_takes_over_a_stuck_episode_and_its_actions_are_demonstrations() -> None:
    """A policy that steps forward and back makes no progress: after W steps the controller
    takes over (its actions marked expert) and fetches the can; a policy that drives towards
    the can is left alone, and without guidance active no rescue happens."""
    k, w = 16, 10
    guide = Guide(
        k,
        episode_p=0.0,
        epsilon=0.0,
        until_updates=None,
        rng=np.random.default_rng(2),
        rescue_steps=w,
    )
    assert guide.enabled
    env = VectorArena(k, seed=2)
    env.reset(seed=2)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=0)
    done = np.zeros(k, bool)
    success = np.zeros(k, bool)
    for t in range(world.MAX_EPISODE_STEPS):
        loop = world.FORWARD if t % 2 == 0 else world.BACKWARD  # a two-pose loop
        actions = guide.override(np.full(k, loop), env.poses()[0])
        live = ~done
        if t < w:  # too early to judge: the policy's own actions
            assert (actions[live] == loop).all() and not guide.expert.any()
        else:  # every arena stuck since step 0: rescued at step w, the controller drives
            assert guide.rescued[live].all() and guide.expert[live].all()
        _, _, term, trunc, info = env.step(actions)
        guide.observe(actions, info["collision"])
        success |= np.asarray(info["success"]) & ~done
        ended = np.asarray(term) | np.asarray(trunc)
        done |= ended  # an ended arena stays guided: no second rescue in this test
        if done.all():
            break
    assert success.mean() >= 0.9 and guide.rescues == k
    assert guide.share() == 0.0 and guide.rescue_share() == 1.0  # none drawn, all rescued


def test_a_rescue_leaves_progress_alone_and_stops_with_the_guidance() -> None:
    k, w = 8, 10
    guide = Guide(
        k,
        episode_p=0.0,
        epsilon=0.0,
        until_updates=100,
        rng=np.random.default_rng(4),
        rescue_steps=w,
    )
    env = VectorArena(k, seed=4)
    env.reset(seed=4)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=0)
    # the scripted controller's own moves, played as the policy's: progress, so no rescue
    from fusionrl.arena.scripted import ScriptedDriver

    driver = ScriptedDriver(k)
    robot, can = env.poses()
    for i in range(k):
        driver.start(i, robot[i], can[i])
    for _ in range(w + 5):
        robot = env.poses()[0]
        policy = np.array([driver.act(i, robot[i]) for i in range(k)])
        guide.override(policy, robot)
        _, _, _, _, info = env.step(policy)
        for i in range(k):
            driver.done(i, int(policy[i]), bool(info["collision"][i]))
        guide.observe(policy, info["collision"])
    assert guide.rescues < k // 2  # turning first can stall a few; driving to the can does not
    # guidance over (guided_until_updates): episodes that start now are never rescued
    env.reset(seed=5)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=100)
    before = guide.rescues
    for _ in range(3 * w):
        actions = guide.override(np.full(k, world.ROTATE_CW), env.poses()[0])
        assert (actions == world.ROTATE_CW).all()
        _, _, _, _, info = env.step(actions)
        guide.observe(actions, info["collision"])
    assert guide.rescues == before
    for bad, match in (
        ({"rescue_steps": -1}, "rescue_steps"),
        ({"rescue_steps": 5, "rescue_progress_m": 0.0}, "progress"),
    ):
        with pytest.raises(ValueError, match=match):
            Guide(
                2,
                episode_p=0.0,
                epsilon=0.1,
                until_updates=None,
                rng=np.random.default_rng(0),
                **bad,
            )
