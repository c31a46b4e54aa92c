"""``fusion probe``: a learning probe, the whole training loop in one process without zenoh.

It runs the same two steps as ``fusion train``, joined by an in-process replay table: the
actor's step (:class:`fusionrl.actors.acting.ActorStep`: exploration, guidance, sensor hiding,
n-step returns), the replay's storage and its sampling (uniform or prioritized as
``fusionrl.replay.sampling`` says), the learner's step (:class:`fusionrl.learner.step.Learner`: the
rule of ``learner.mode``, the schedules, the target update, the priorities) on the same settings,
but in one loop with an exact ratio of acting to learning:
``cluster.actors x actor.env_steps_per_update`` env steps per update (with
``actor.budget_actors`` = B, B x, the run's budget shared among its actors, as
``fusionrl/actors/pacing.py`` shares it; one actor of ``cluster.actors x actor.num_envs`` arenas).
So a recipe's learning curve is a function of its settings and seed alone, not of the machine's
speed, and two probes can run side by side on two cores. Learning research (docs/learning.md)
compares recipes with it; the recipe that wins is then checked with ``fusion train``.

Every ``eval_every`` updates it evaluates the greedy policy on fixed starts drawn with
``eval_seed`` (never the shipped 100) and yields one record: success rate, share within 10 cm,
median return, normalised score, wall time, env steps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from fusionrl.core.config import ReplayConfig, Settings
from fusionrl.core.spec import NUM_ACTIONS
from fusionrl.core.wire import Transitions

__all__ = ["ProbeResult", "probe"]


@dataclass
class ProbeResult:
    """The probe's trained network and its last evaluation record."""

    net: Any
    record: dict[str, Any]


class _Replay:
    """The replay between the two steps, in process: the replay service's own table
    (:class:`fusionrl.replay.table.Table`, uniform or prioritized as ``fusionrl.replay.sampling``
    says, without the network) as the actor step's experience sink, the learner step's batch
    source and its priority sink. The probe paces acting against learning itself, so the table's
    samples-per-insert limiter is off."""

    def __init__(self, rc: ReplayConfig, *, batch_size: int, seed: int) -> None:
        from fusionrl.replay.table import Table

        self.table = Table(rc.model_copy(update={"samples_per_insert": None}), seed=rc.seed + seed)
        self.batch_size = batch_size

    def insert(self, t: Transitions) -> None:
        self.table.store(t, sender="probe")

    def flush(self, timeout_s: float = 10.0) -> bool:
        return True  # nothing in flight

    def sample(self, timeout_s: float | None = None) -> Transitions:
        got = self.table.sample(self.batch_size, wait_s=0.0)
        if not isinstance(got, Transitions):
            raise RuntimeError(f"the probe's replay refused a sample: {got.reason} {got.detail}")
        return got

    def send(
        self, index: np.ndarray, td_abs: np.ndarray, *, learner_step: int, total_updates: int
    ) -> None:
        self.table.apply_priorities(
            index, td_abs, learner_step=learner_step, total_updates=total_updates
        )


def probe(
    settings: Settings,
    *,
    updates: int | None = None,
    eval_every: int = 5_000,
    eval_episodes: int = 100,
    eval_seed: int = 101,
    seed: int = 0,
    result: list[ProbeResult] | None = None,
    snapshot: Callable[[int, Any], None] | None = None,
) -> Iterator[dict[str, Any]]:
    """Train in-process; yield an evaluation record every ``eval_every`` updates (and at the end).

    ``updates`` (default ``learner.total_updates``) may stop the run early; the schedules
    (epsilon, the learning rate's annealing) are those of the configured run either way.

    ``result``, if given, receives the trained network and last record when the loop ends;
    ``snapshot(update, network)``, if given, is called with the online network at every record
    (before it is yielded), e.g. to keep the weights along the curve.
    """
    import torch

    from fusionrl.actors.acting import ActorStep, NetworkPolicy
    from fusionrl.arena import VectorArena
    from fusionrl.evaluation import draw_configs, evaluate, quality, references
    from fusionrl.learner.learner import pick_device
    from fusionrl.learner.rules import Batch
    from fusionrl.learner.step import Learner

    lc, ac = settings.learner, settings.actor
    total = updates or lc.total_updates
    torch.set_num_threads(lc.threads)
    k = ac.num_envs * max(1, settings.cluster.actors)
    # fusionrl/actors/pacing.py: with a budget the run takes budget_actors x the rate whatever its
    # number of actors (each takes budget_actors / alive of it); without, each actor the rate
    paced_actors = ac.budget_actors or max(1, settings.cluster.actors)
    per_update = (ac.env_steps_per_update or 1.0) * paced_actors
    table = _Replay(settings.replay, batch_size=lc.batch_size, seed=seed)
    device = pick_device(lc.device)  # learner.device, as fusion learner (auto: CUDA if present)
    learner = Learner(lc, seed=lc.seed + seed, priorities=table, device=device)
    policy = NetworkPolicy(NUM_ACTIONS)
    policy.net = learner.state.online  # no lag: the actors act with the learner's network
    env = VectorArena(k, config=settings.arena, seed=seed)
    acting = ActorStep(
        env,
        ac,
        gamma=lc.gamma,
        rng=np.random.default_rng(seed),
        episode_block=0,
        privileged=lc.privileged,
        prev_action=lc.takes_prev_action,
    )
    acting.reset(seed=seed)
    configs = draw_configs(eval_episodes, eval_seed)
    refs = references(configs, seed=eval_seed, arena=settings.arena)
    t0 = time.monotonic()

    def act(learner_step: int) -> None:
        if (done := acting.step(policy, learner_step=learner_step).transitions) is not None:
            table.insert(done)

    pretrain_s, pretrained = 0.0, dict[str, float]()
    if lc.pretrain_bearing_updates > 0:  # the trunk fitted to the privileged bearing first
        from fusionrl.learner.pretrain import pretrain_bearing, privileged_states

        got = pretrain_bearing(
            learner,
            privileged_states(lc.pretrain_bearing_states, seed=seed + 70_000, arena=settings.arena),
            updates=lc.pretrain_bearing_updates,
            batch_size=lc.pretrain_batch_size,
            lr=lc.pretrain_bearing_lr,
            seed=seed,
        )
        pretrained.update(
            bearing_loss=got["loss"], bearing_side_acc=got["side_acc"], bearing_s=got["seconds"]
        )
    if lc.pretrain_updates > 0:  # DQfD's pre-training on scripted demonstrations
        pretrain_s = _pretrain(learner, table, settings, seed=seed)
    while table.table.storage.size < settings.replay.min_size_to_sample:
        act(0)
    credit = 0.0
    meters = {"loss": 0.0, "avg_max_q": 0.0}
    if lc.aux_weight > 0:  # the auxiliary loss's own figures (learner.aux_weight)
        meters.update({"aux_loss": 0.0, "aux_side_acc": 0.0})
    if lc.turn_margin_weight > 0:  # the turn margin's (learner.turn_margin_weight)
        meters.update({"turn_loss": 0.0, "turn_share": 0.0})
    n_meter = 0
    record: dict[str, Any] = {}

    def evaluation() -> dict[str, Any]:
        q = quality(
            evaluate(
                learner.state.online, configs=configs, arena=settings.arena, device=str(device)
            ),
            refs,
        )
        keys = (
            "success_rate",
            "within_10cm",
            "median_return",
            "normalised_score",
            "median_final_distance_m",
            "stand_still_median_return",
        )
        return {key: q[key] for key in keys}

    if lc.pretrain_updates > 0 or pretrained:  # what the pre-training alone gives
        yield {
            "update": 0,
            "pretrain_updates": learner.pretrain_steps,
            "pretrain_s": round(pretrain_s, 1),
            **pretrained,
            "wall_s": round(time.monotonic() - t0, 1),
            "env_steps": acting.env_steps,
            **evaluation(),
        }
    for step in range(1, total + 1):
        credit += per_update
        while credit >= k:  # the exact ratio: per_update env steps per update
            act(step)
            credit -= k
        metrics = learner.step(Batch.from_transitions(table.sample(), gamma=lc.gamma))
        for name in meters:
            meters[name] += metrics[name]
        n_meter += 1
        if step % eval_every == 0 or step == total:
            record = {
                "update": step,
                "wall_s": round(time.monotonic() - t0, 1),
                "env_steps": acting.env_steps,
                "epsilon": round(acting.schedule(step), 4),
                "guided_share": round(acting.guided_share(), 3),
                **{name: total_ / max(n_meter, 1) for name, total_ in meters.items()},
                **evaluation(),
            }
            meters = dict.fromkeys(meters, 0.0)
            n_meter = 0
            if snapshot is not None:
                snapshot(step, learner.state.online)
            yield record
    env.close()
    if result is not None:
        result.append(ProbeResult(learner.state.online, record))


def _pretrain(learner: Any, table: _Replay, settings: Settings, *, seed: int) -> float:
    """Fill the replay with scripted demonstrations and pre-train on them
    (``learner.pretrain_updates``); returns the wall seconds both took."""
    from fusionrl.actors.demos import scripted_demonstrations
    from fusionrl.arena import VectorArena
    from fusionrl.learner.rules import Batch

    lc, t0 = settings.learner, time.monotonic()
    env = VectorArena(64, config=settings.arena, seed=seed + 50_000)
    try:
        for chunk in scripted_demonstrations(
            env,
            settings.actor,
            transitions=lc.pretrain_transitions,
            gamma=lc.gamma,
            seed=seed + 50_000,
            privileged=lc.privileged,
            prev_action=lc.takes_prev_action,
        ):
            table.insert(chunk)
    finally:
        env.close()
    for _ in range(lc.pretrain_updates):
        got = table.table.sample(lc.pretrain_batch_size, wait_s=0.0)
        if not isinstance(got, Transitions):
            raise RuntimeError(f"the probe's replay refused a sample: {got.reason} {got.detail}")
        learner.pretrain_step(Batch.from_transitions(got, gamma=lc.gamma))
    return time.monotonic() - t0


def time_to(records: list[dict[str, Any]], key: str, level: float) -> float | None:
    """Wall seconds of the first record whose ``key`` reaches ``level`` (None: never)."""
    for rec in records:
        if rec.get(key, -math.inf) >= level:
            return float(rec["wall_s"])
    return None
