"""Acting paced to learning, with one experience budget shared by all the run's actors.

An actor may take ``warmup_env_steps`` env steps before its first weights, then
``env_steps_per_update`` per learner update (the learner's step comes with every weights
message); it waits for the learner otherwise, at most ``actor.max_pause_s`` at a time so a stalled
learner never deadlocks the run. That is a per-actor ratio: with N actors the run takes N times
as much experience per update, and on a machine of few cores N actors that act flat out starve
the learner (measured: 40 actors, 5-7 updates/s against 168 with 2).

``actor.budget_actors`` = B turns the ratio into a budget for the whole run: each actor's rates
(warm-up, env steps per update, ``max_env_steps_per_s``) are scaled by ``B / alive``, where
``alive`` is the number of actors holding a liveliness token (:class:`ActorCount`). The run
then takes B x ``env_steps_per_update`` env steps per update whatever its number of actors: more
actors only spread the same experience over more arenas, and fewer act faster each. The share is
not capped at 1: the replay's ``samples_per_insert`` is sized for B actors, and one actor of a
budget for two, held at its own rate, gave the replay half the inserts it waits for per update
(the compose stack's first run: the learner stopped at 1,360 updates, the actor at 4 env
steps/s waiting for it, each released by ``max_pause_s`` only). The actors agree without a
coordinator: each counts the tokens itself, so it works the same under ``fusion train`` and
compose. A message shrinks with the share too (:func:`shared_batch`).

:class:`ExperienceBudget` is a token bucket in env steps: credit grows with the learner's
progress at the share of the moment, so an actor that joins late, or a run that grows from 2 to
40 actors, changes only the rate from then on (no burst of the steps the newcomer "missed").
A newcomer, an actor whose first weights come from a learner past step 0, takes its share of
the warm-up once (``warmup_env_steps x share``), then the rate: beyond the budget's rate, but
what replaces the experience an actor took with it when it went. The swarm test measured why it
stays: without it (tried 2026-12-25), the six actors rescheduled after a node's loss had no
credit until the learner moved, the learner waited at the replay's rate limiter for the
inserts the lost actors never made, and it went 67 s without a batch (8 s with it); only the
liveness steps after ``max_pause_s`` moved it. Every step is charged, the liveness step too:
credit may go below zero and the next updates' credit pays it back.

Credit an actor could not spend is kept, whatever the share it was earned at: the learner trained
ahead of that experience (on the replay's ``samples_per_insert_tolerance``), and the steps that
pay it back restore the replay's slack. Dropping it, or scaling it down when the share falls,
leaves the replay's rate limiter at its bound, where the learner waits for the inserts of the
next weights' credit and the actors for those weights: a pure-logic run of the swarm test's
schedule (one actor of a budget for 2, too slow alone for the learner, then 12) fell to 1-4
updates/s that way. So after a phase where the actors could not keep up, the run takes more than
``B x env_steps_per_update`` per update until that credit is spent, for as long as the actors'
speed sets.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ActorCount", "ExperienceBudget", "share_of", "shared_batch"]


def share_of(budget_actors: int | None, alive: int) -> float:
    """The factor on one actor's rates: ``budget_actors / alive``; 1 without a budget."""
    if budget_actors is None:
        return 1.0
    return budget_actors / max(1, alive)


def shared_batch(publish_batch: int, share: float) -> int:
    """Transitions per experience message at this share: ``publish_batch x share``, at least 1
    and at most ``publish_batch`` (a lone actor of a larger budget sends more messages, not
    larger ones).

    What the actors hold back, not yet sent, is then at most ``budget_actors x publish_batch``
    for the whole run. With a full batch each, 40 actors held 40 x 256 transitions while the
    learner's rate limiter waited for inserts, and the learner stalled (measured in a load
    run); the warm-up share of 16 actors (187 env steps) did not even fill one batch.
    """
    return max(1, int(publish_batch * min(1.0, share)))


class ExperienceBudget:
    """Env steps one actor may still take: ``warmup x share`` until the learner's first update,
    then ``rate x share`` more per learner update seen. ``rate`` None: unpaced (always allows).

    Until that first update the warm-up allowance follows the share of the moment, so actors
    that start together take their own part of it only, though each may see only itself for an
    instant; after it nothing is taken back.
    """

    def __init__(self, *, env_steps_per_update: float | None, warmup_env_steps: int) -> None:
        if env_steps_per_update is not None and env_steps_per_update <= 0:
            raise ValueError(f"env_steps_per_update must be > 0, got {env_steps_per_update}")
        if warmup_env_steps < 0:
            raise ValueError(f"warmup_env_steps must be >= 0, got {warmup_env_steps}")
        self._rate = env_steps_per_update
        self._warmup = warmup_env_steps
        self._credit: float | None = None
        self._warmup_given = 0.0  # the warm-up allowance granted so far
        self._learning = False  # a learner update seen: the warm-up is over
        self._base_step: int | None = None

    def advance(self, learner_step: int | None, share: float = 1.0) -> None:
        """Account the learner's progress. ``learner_step`` None: no weights yet (warm-up only).
        The first step seen is the baseline: only updates after it earn credit."""
        if self._rate is None:
            return
        if not self._learning:
            allowance = self._warmup * share
            self._credit = (self._credit or 0.0) + allowance - self._warmup_given
            self._warmup_given = allowance
        if learner_step is None:
            return
        step = max(0, int(learner_step))
        self._learning = self._learning or step > 0
        if self._base_step is None or step < self._base_step:  # first weights, or a new learner
            self._base_step = step
            return
        self._credit = (self._credit or 0.0) + (step - self._base_step) * self._rate * share
        self._base_step = step

    @property
    def credit(self) -> float | None:
        """Env steps this actor may still take now (below zero: owed); None unpaced or before
        the first advance."""
        return None if self._rate is None else self._credit

    def allows(self, env_steps: int) -> bool:
        """May the actor take ``env_steps`` more now?"""
        if self._rate is None:
            return True
        if self._credit is None:
            self.advance(None)
        return (self._credit or 0.0) >= env_steps

    def spend(self, env_steps: int) -> None:
        if self._rate is not None:
            if self._credit is None:
                self.advance(None)
            self._credit = (self._credit or 0.0) - env_steps


class ActorCount:
    """How many actors hold a liveliness token (``alive/actor/<id>``), this one included once its
    own token is out; at least 1. A liveliness subscriber with history
    (:class:`fusionrl.core.stats.Members`), so members that joined before this one count."""

    def __init__(self, session: Any, keys: Any) -> None:
        from fusionrl.core.stats import Members

        self._members = Members.subscribe(session, keys)

    def count(self) -> int:
        return max(1, len(self._members.ids("actor")))

    def close(self) -> None:
        self._members.close()
