"""One experience budget for the whole run (fusionrl/actors/pacing.py), as the swarm test scales
it: one actor of a budget for 2, then 12.

Pure logic: several :class:`ExperienceBudget` instances, a learner that publishes its step every
100 updates (the local preset's ``publish_period_updates``), actors that join while it learns.
"""

from __future__ import annotations

import pytest

from fusionrl.actors.pacing import ExperienceBudget, share_of

B, RATE, WARMUP, PUBLISH = 2, 4.0, 1500, 100  # the local preset's budget_actors, pacing, warm-up


def _budget() -> ExperienceBudget:
    return ExperienceBudget(env_steps_per_update=RATE, warmup_env_steps=WARMUP)


def _spend(budget: ExperienceBudget, most: float = float("inf"), k: int = 1) -> int:
    """Take what the budget allows, at most ``most`` env steps (an actor's speed per message)."""
    taken = 0
    while taken + k <= most and budget.allows(k):
        budget.spend(k)
        taken += k
    return taken


class _Run:
    """Actors and a learner publishing every ``PUBLISH`` updates; each actor takes, at every
    weights message, what its budget allows (at most ``speed`` env steps)."""

    def __init__(self) -> None:
        self.budgets: list[ExperienceBudget] = []
        self.speed: list[float] = []
        self.env_steps = 0

    def join(self, step: int | None, speed: float = float("inf")) -> None:
        self.budgets.append(_budget())
        self.speed.append(speed)
        self.message(step, only=len(self.budgets) - 1)

    def message(self, step: int | None, only: int | None = None) -> None:
        share = share_of(B, len(self.budgets))
        for i, budget in enumerate(self.budgets):
            if only is None or i == only:
                budget.advance(step, share)
                self.env_steps += _spend(budget, self.speed[i])


def test_a_newcomer_takes_its_share_of_the_warm_up_once_then_the_rate() -> None:
    """An actor whose first weights come at step 5,000 takes 1500 x share once (what replaces
    the experience of an actor that went: pacing.py says why), then the rate, never the
    updates it missed."""
    budget = _budget()
    share = share_of(B, 12)
    budget.advance(5_000, share)
    assert _spend(budget) == pytest.approx(WARMUP * share, abs=1)
    budget.advance(5_100, share)
    assert _spend(budget) == pytest.approx(100 * RATE * share, abs=1)
    budget.advance(5_200, share)
    assert _spend(budget) == pytest.approx(100 * RATE * share, abs=1)  # no second warm-up


def test_the_warm_up_still_comes_to_the_actors_there_before_learning() -> None:
    """First weights at step 0 (the learner's first publish, before its first update): the
    warm-up is given, at the share of the moment, and kept once learning starts."""
    a, b = _budget(), _budget()
    for budget in (a, b):
        budget.advance(0, share_of(B, 2))
    assert _spend(a) + _spend(b) == B * WARMUP
    for budget in (a, b):
        budget.advance(100, share_of(B, 2))
    assert _spend(a) + _spend(b) == B * RATE * 100


def test_scaling_1_to_12_actors_holds_the_run_budget() -> None:
    """The swarm test's schedule: one actor from the start, the learner's first update, then 11
    actors joining one by one while it learns. Once the newcomers' warm-ups are taken, every
    update brings the run B x rate = 8 env steps whatever its actor count, and the run's total is
    its warm-up, each newcomer's share of one, and 8 per update."""
    run = _Run()
    run.join(None)  # before the learner's first weights: the warm-up, all of it (alone)
    run.message(0)
    assert run.env_steps == B * WARMUP
    step = 0
    for _ in range(5):  # learning, one actor
        step += PUBLISH
        run.message(step)
    before_scaling = run.env_steps
    start = step
    for _ in range(11):  # one newcomer per weights message
        step += PUBLISH
        run.message(step)
        run.join(step)
    joined = run.env_steps
    for _ in range(19):
        step += PUBLISH
        run.message(step)
    per_update = (run.env_steps - joined) / (19 * PUBLISH)
    assert per_update == pytest.approx(B * RATE, rel=0.01)
    newcomers = sum(WARMUP * B / n for n in range(2, 13))  # each one's share when it joined
    assert run.env_steps - before_scaling == pytest.approx(
        newcomers + B * RATE * (step - start), rel=0.01
    )
    assert run.env_steps == pytest.approx(B * WARMUP + newcomers + B * RATE * step, rel=0.01)


def test_credit_earned_at_a_larger_share_is_kept_and_paid_back() -> None:
    """One actor alone cannot keep up with the learner (it takes 300 env steps per weights
    message of 800): the learner trains ahead on the replay's tolerance, and its credit grows.
    Scaled to 12, that credit is kept (not scaled down: the replay's rate limiter would stay at
    its bound), so the run takes more than 8 per update until it is spent, and then exactly 8;
    over the run, one warm-up, the newcomers' shares of one and 8 per update."""
    run = _Run()
    run.join(None, speed=300)
    run.message(0)
    step = 0
    for _ in range(20):
        step += PUBLISH
        run.message(step)
    owed = sum(b._credit or 0.0 for b in run.budgets)
    assert owed == pytest.approx(B * WARMUP + B * RATE * 2_000 - 22 * 300)  # 12,400
    for _ in range(11):
        run.join(step)
    while run.budgets[0].allows(1):  # the first actor pays back at its speed
        step += PUBLISH
        run.message(step)
    newcomers = sum(WARMUP * B / n for n in range(2, 13))
    assert run.env_steps == pytest.approx(
        B * WARMUP + newcomers + B * RATE * step, abs=B * RATE * PUBLISH
    )
    taken, start = run.env_steps, step
    for _ in range(20):
        step += PUBLISH
        run.message(step)
    assert (run.env_steps - taken) / (step - start) == pytest.approx(B * RATE, rel=0.01)


def test_the_liveness_step_is_charged_and_paid_back() -> None:
    """With no credit the actor steps anyway after max_pause_s (the loop calls spend without
    allows): credit goes below zero and the next updates' credit pays it back, so N actors
    waiting on a slow learner do not add N steps per max_pause_s to the run's budget."""
    budget = _budget()
    share = share_of(B, 12)
    budget.advance(0, share)  # there from the start: its warm-up, taken
    budget.advance(5_000, share)
    _spend(budget)
    for _ in range(5):  # five pauses, each ending in one forced step
        assert not budget.allows(1)
        budget.spend(1)
    budget.advance(5_100, share)
    assert _spend(budget) == pytest.approx(100 * RATE * share - 5, abs=1)
