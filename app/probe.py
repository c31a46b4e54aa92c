"""``fusion probe``: a learning probe, the whole training loop in one process without zenoh.

It runs the same parts as ``fusion train`` (the actor's transitions and n-step returns, the
guided exploration, the replay's storage and its sampling, uniform or prioritized as
``replay.sampling`` says, the learner's double-DQN rule, optimiser and target update) on the
same settings, but in one loop with an exact ratio of acting to learning:
``cluster.actors x actor.env_steps_per_update`` env steps per update (at most
``actor.budget_actors x``, the run's budget shared among its actors; one actor of
``cluster.actors x actor.num_envs`` arenas). So a recipe's learning curve is a
function of its settings and seed alone, not of the machine's speed, and two probes can run
side by side on two cores. Learning research (docs/learning.md) compares recipes with it; the
recipe that wins is then checked with ``fusion train``.

Every ``eval_every`` updates it evaluates the greedy policy on fixed starts drawn with
``eval_seed`` (never the shipped 100) and yields one record: success rate, share within 10 cm,
median return, normalised score, wall time, env steps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from fusion.config import Settings
from fusion.spec import NUM_ACTIONS

__all__ = ["ProbeResult", "probe"]


@dataclass
class ProbeResult:
    """The probe's trained network and its last evaluation record."""

    net: Any
    record: dict[str, Any]


def probe(
    settings: Settings,
    *,
    updates: int | None = None,
    eval_every: int = 5_000,
    eval_episodes: int = 100,
    eval_seed: int = 101,
    seed: int = 0,
    result: list[ProbeResult] | None = None,
) -> Iterator[dict[str, Any]]:
    """Train in-process; yield an evaluation record every ``eval_every`` updates (and at the end).

    ``updates`` (default ``learner.total_updates``) may stop the run early; the schedules
    (epsilon, the learning rate's annealing) are those of the configured run either way.

    ``result``, if given, receives the trained network and last record when the loop ends.
    """
    import torch

    from actors.actor import EpisodeBook, assemble_transitions, successor_obs
    from actors.arena import VectorArena
    from actors.evaluation import draw_configs, evaluate, quality, references
    from actors.exploration import epsilon_greedy, schedule_from_config
    from actors.guide import Guide
    from actors.nstep import NStepReturns
    from learner import rules
    from learner.optimizer import make_optimizer
    from models import make_q_network
    from models.policy import q_values
    from replay.sampling import PrioritizedSampler, UniformSampler
    from replay.storage import Storage

    lc, ac, rc = settings.learner, settings.actor, settings.replay
    total = updates or lc.total_updates
    torch.set_num_threads(lc.threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    k = ac.num_envs * max(1, settings.cluster.actors)
    paced_actors = max(1, settings.cluster.actors)
    if ac.budget_actors is not None:  # actors/pacing.py: one budget, shared by the actors
        paced_actors = min(paced_actors, ac.budget_actors)
    per_update = (ac.env_steps_per_update or 1.0) * paced_actors
    env = VectorArena(k, config=settings.arena, seed=seed)
    obs, _ = env.reset(seed=seed)
    book = EpisodeBook(k, actor_index=0, block=0)
    returns = NStepReturns(k, n=ac.n_step, gamma=lc.gamma)
    guide = Guide.from_config(k, ac, rng)
    guide.new_episodes(np.arange(k), *env.poses(), learner_step=0)
    schedule = schedule_from_config(ac, actor_index=0)
    online = make_q_network(lc.architecture, seed=lc.seed + seed)
    target = make_q_network(lc.architecture, seed=lc.seed + seed)
    target.load_state_dict(online.state_dict())
    optimizer = make_optimizer(online, lr=lc.lr)
    dqn_cfg = rules.DQNConfig.from_settings(lc)
    storage = Storage(rc.capacity, obs_rows=rc.obs_rows)
    sampler = UniformSampler(rc.seed + seed)
    # prioritized: the replay's sum tree, updated after every update (no network in between)
    per = (
        PrioritizedSampler.from_config(rc, seed=rc.seed + seed)
        if rc.sampling == "prioritized"
        else None
    )
    td_abs = torch.empty(lc.batch_size) if per is not None else None
    configs = draw_configs(eval_episodes, eval_seed)
    refs = references(configs, seed=eval_seed, arena=settings.arena)
    env_steps = 0
    t0 = time.monotonic()

    def act_and_store(learner_step: int) -> None:
        nonlocal obs, env_steps
        eps = schedule(learner_step) if learner_step > 0 else 1.0
        actions = epsilon_greedy(
            q_values(online, obs["scans"], obs["present"]), eps, rng, num_actions=NUM_ACTIONS
        )
        robot, _can = env.poses()
        actions = guide.override(actions, robot)
        next_obs, reward, terminated, truncated, info = env.step(actions)
        guide.observe(actions, info["collision"])
        one = assemble_transitions(
            obs, actions, reward, successor_obs(next_obs, info), terminated, truncated,
            weights_version=0, episode_ids=book.ids, episode_steps=book.steps,
        )  # fmt: skip
        if (done := returns.push(one)) is not None:
            head, tail = storage.head, storage.tail
            storage.insert(done, sender="probe")
            if per is not None:
                per.track(head_before=head, tail_before=tail, head=storage.head, tail=storage.tail)
        ended = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        book.advance(reward, ended)
        if ended.any():
            guide.new_episodes(np.flatnonzero(ended), *env.poses(), learner_step=learner_step)
        obs = next_obs
        env_steps += k

    while storage.size < rc.min_size_to_sample:
        act_and_store(0)
    credit = 0.0
    meters = {"loss": 0.0, "avg_max_q": 0.0}
    n_meter = 0
    record: dict[str, Any] = {}
    for step in range(1, total + 1):
        credit += per_update
        while credit >= k:
            act_and_store(step)
            credit -= k
        if rules.scheduled(lc.lr_final, lc.lr_warmup_updates):
            # the schedule of the configured run (learner.total_updates), even when the probe
            # stops earlier: a short probe is the start of that run
            rules.set_learning_rate(optimizer, rules.learning_rate(
                step - 1, lr=lc.lr, lr_final=lc.lr_final, total_updates=lc.total_updates,
                warmup_updates=lc.lr_warmup_updates,
            ))  # fmt: skip
        if per is None:
            sampled = storage.gather(sampler.offsets(storage.size, lc.batch_size))
        else:  # beta anneals over the configured run's budget, as the learner sends it
            per.set_progress(step - 1, lc.total_updates)
            index, weight = per.sample(lc.batch_size, head=storage.head, tail=storage.tail)
            sampled = storage.gather(index - storage.head)
            sampled.sample_weight = weight
        batch = rules.Batch.from_transitions(sampled, gamma=lc.gamma)
        metrics = rules.dqn_update(online, target, optimizer, batch, dqn_cfg, td_abs_out=td_abs)
        if per is not None and td_abs is not None:
            per.update(index, td_abs.numpy(), head=storage.head, tail=storage.tail)
        if lc.target_update == "soft":
            rules.soft_update(target, online, lc.target_tau)
        elif step % lc.target_period_updates == 0:
            rules.hard_update(target, online)
        for name in meters:
            meters[name] += metrics[name]
        n_meter += 1
        if step % eval_every == 0 or step == total:
            q = quality(evaluate(online, configs=configs, arena=settings.arena), refs)
            record = {
                "update": step,
                "wall_s": round(time.monotonic() - t0, 1),
                "env_steps": env_steps,
                "epsilon": round(schedule(step), 4),
                "guided_share": round(guide.share(), 3),
                "loss": meters["loss"] / max(n_meter, 1),
                "avg_max_q": meters["avg_max_q"] / max(n_meter, 1),
                **{key: q[key] for key in (
                    "success_rate", "within_10cm", "median_return", "normalised_score",
                    "median_final_distance_m", "stand_still_median_return",
                )},
            }  # fmt: skip
            meters = dict.fromkeys(meters, 0.0)
            n_meter = 0
            yield record
    env.close()
    if result is not None:
        result.append(ProbeResult(online, record))


def time_to(records: list[dict[str, Any]], key: str, level: float) -> float | None:
    """Wall seconds of the first record whose ``key`` reaches ``level`` (None: never)."""
    for rec in records:
        if rec.get(key, -math.inf) >= level:
            return float(rec["wall_s"])
    return None
