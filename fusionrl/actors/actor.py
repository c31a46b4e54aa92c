"""The actor process: K arenas, batched epsilon-greedy inference, experience to the replay.

The step itself is :class:`fusionrl.actors.acting.ActorStep` (pure of transport). :func:`actor_loop`
reads top to bottom around it: take the newest weights from a
:class:`fusionrl.core.seams.WeightsSource` if any arrived (paced to learning, wait for them), step
the K arenas once, push full batches into an :class:`fusionrl.core.seams.ExperienceSink`, a stats
record about once a second. :func:`run_actor` is the shell: it opens the zenoh session and hands the
loop the replay's ``Inserter``, a ``WeightsClient`` (or a fixed weights file) and the
``Announcer``.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from fusionrl.actors.acting import NetworkPolicy
from fusionrl.core.config import Settings
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.seams import ExperienceSink, StatsSink, WeightsSource
from fusionrl.core.wire import Transitions

__all__ = ["ActorStats", "actor_loop", "bench_actor_loop", "run_actor"]

log = logging.getLogger(__name__)


class ActorStats:
    """Counters behind the ~1 Hz stats record (docs/actor-learner.md has the glossary)."""

    def __init__(self, num_sensors: int = 3, window: int = 100) -> None:
        self.env_steps = 0
        self.episodes = 0
        self.paused_s = 0.0  # waiting for the learner (pacing), in total
        self.returns: collections.deque[float] = collections.deque(maxlen=window)
        self.successes: collections.deque[float] = collections.deque(maxlen=window)
        self._present_sum = np.zeros(num_sensors, dtype=np.float64)
        self._seen_sum = np.zeros(num_sensors, dtype=np.float64)
        self._present_n = 0
        self._period_start_s = time.monotonic()
        self._period_env_steps = 0

    def step(self, present: np.ndarray, seen: np.ndarray | None = None) -> None:
        """One vector step: ``present`` as the arena gave it, ``seen`` as the policy got it."""
        self.env_steps += present.shape[0]
        self._period_env_steps += present.shape[0]
        self._present_sum += present.sum(axis=0)
        self._seen_sum += (present if seen is None else seen).sum(axis=0)
        self._present_n += present.shape[0]

    def episode(self, ret: float, success: bool) -> None:
        self.episodes += 1
        self.returns.append(ret)
        self.successes.append(float(success))

    def record(self) -> dict[str, Any]:
        """The numbers of this period; restarts the rate and sensor counters."""
        now = time.monotonic()
        elapsed = max(now - self._period_start_s, 1e-9)
        present = self._present_sum / max(self._present_n, 1)
        seen = self._seen_sum / max(self._present_n, 1)
        rec = {
            "actor/env_steps": self.env_steps,
            "actor/env_steps_per_s": self._period_env_steps / elapsed,
            "actor/paused_s": round(self.paused_s, 2),
            "actor/episodes": self.episodes,
            "actor/mean_return": float(np.mean(self.returns)) if self.returns else None,
            "actor/success_rate": float(np.mean(self.successes)) if self.successes else None,
            "actor/sensor_present": [round(float(p), 4) for p in present],
            "actor/sensor_seen": [round(float(p), 4) for p in seen],
        }
        self._period_start_s, self._period_env_steps = now, 0
        self._present_sum[:] = 0.0
        self._seen_sum[:] = 0.0
        self._present_n = 0
        return rec


def _pace(due_s: float, stop: threading.Event, max_debt_s: float = 1.0) -> float:
    """Sleep until ``due_s``; returns the next step's base. A loop that fell behind (a stall on
    back-pressure) catches up at most ``max_debt_s`` in a burst, never the whole stall."""
    now = time.monotonic()
    if due_s > now:
        stop.wait(due_s - now)
        return due_s
    return max(due_s, now - max_debt_s)


def _role_of(keys: Any, key: str) -> str | None:
    try:
        return str(keys.parse_role_id(key)[0])
    except ValueError:
        return None


def _wait_for_replay(session: Any, keys: Any, timeout_s: float, stop: threading.Event) -> bool:
    """Wait until some replay holds its liveliness token (``alive/replay/<id>``), at most
    ``timeout_s``: a put with no subscriber is lost, even with congestion control BLOCK."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        remaining = deadline - time.monotonic()
        for reply in session.liveliness().get(
            keys.alive_all, timeout=max(min(remaining, 1.0), 0.1)
        ):
            if reply.ok is not None and _role_of(keys, str(reply.ok.key_expr)) == "replay":
                return True
        if remaining <= 0:
            return False
        stop.wait(min(0.25, remaining))
    return False


def actor_loop(
    settings: Settings,
    *,
    actor_index: int,
    policy: NetworkPolicy,
    sink: ExperienceSink,
    weights: WeightsSource | None,
    stats_sink: StatsSink,
    stop: threading.Event,
    alive_actors: Callable[[], int] = lambda: 1,
    extra_stats: Callable[[], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Act in K arenas until ``stop`` (or ``actor.max_env_steps``); returns the last record.

    ``weights`` None: ``policy`` stays as given (a fixed file: a teacher generating refinement
    data, Sec. V-C); otherwise the loop takes each newer version from it. ``alive_actors``
    counts the run's actors (``actor.budget_actors`` shares one budget among them);
    ``extra_stats`` adds the transport's own counters to each record.
    """
    import torch

    from fusionrl.actors.acting import ActorStep
    from fusionrl.actors.pacing import ExperienceBudget, share_of, shared_batch
    from fusionrl.arena import VectorArena

    cfg = settings.actor
    # One thread: several processes share the cores; the speed comes from batching K arenas.
    torch.set_num_threads(1)
    seed = cfg.seed + actor_index
    env = VectorArena(cfg.num_envs, config=settings.arena, seed=seed)
    acting = ActorStep(
        env,
        cfg,
        gamma=settings.learner.gamma,
        rng=np.random.default_rng(seed),
        actor_index=actor_index,
        privileged=settings.learner.privileged,
        prev_action=settings.learner.takes_prev_action,
    )
    stats = ActorStats()
    budget = ExperienceBudget(
        env_steps_per_update=cfg.env_steps_per_update, warmup_env_steps=cfg.warmup_env_steps
    )
    epsilon, share = 1.0, 1.0

    def insert(batch: Transitions) -> None:
        while True:  # BLOCK semantics: a slow replay slows us down, we do not drop data
            try:
                sink.insert(batch)
                return
            except TimeoutError:
                log.warning("replay is not draining experience; retrying the batch")
                if stop.is_set():
                    return

    def record() -> dict[str, Any]:
        rec = stats.record()
        rec.update(
            {
                "actor/epsilon": epsilon,
                "actor/weights_version": policy.version,
                "actor/learner_step": policy.learner_step,
                "actor/weights_source": policy.source,
                "actor/acting_randomly": not policy.ready,
                "actor/guided_share": round(acting.guided_share(), 4),
                "actor/rescue_share": round(acting.guide.rescue_share(), 4),
                "actor/budget_share": round(share, 4),
                "actor/budget_credit": None if budget.credit is None else round(budget.credit, 1),
                **(extra_stats() if extra_stats is not None else {}),
            }
        )
        return rec

    def take_weights() -> None:
        if weights is not None and (new := weights.take()) is not None:
            policy.load(new[0], source=new[1])

    last: dict[str, Any] = {}
    try:
        acting.reset(seed=seed)
        pending: list[Transitions] = []
        pending_n = 0
        next_step_s = time.monotonic()
        while not stop.is_set():
            # 1. Newest weights, if any arrived since the last step (never waits). Paced to
            # learning, the actor sleeps here until the learner's progress earns it credit, at
            # most max_pause_s; with budget_actors its share of the run's budget shrinks as
            # actors join (fusionrl/actors/pacing.py).
            share = share_of(cfg.budget_actors, alive_actors())
            take_weights()
            paused_s = 0.0
            while weights is not None and not stop.is_set() and paused_s < cfg.max_pause_s:
                budget.advance(policy.learner_step if policy.version else None, share)
                if budget.allows(cfg.num_envs):
                    break
                t_wait = time.monotonic()
                weights.wait_fresh(min(0.25, cfg.max_pause_s - paused_s))
                paused_s += time.monotonic() - t_wait
                stats.paused_s += time.monotonic() - t_wait
                take_weights()
                # credit at the share of the moment: actors may join or leave during a pause
                share = share_of(cfg.budget_actors, alive_actors())
                if stats_sink.due(cfg.stats_period_s):  # waiting is no reason to go silent
                    stats_sink.publish(last := record())
            if stop.is_set():  # stopped while waiting: no step beyond the budget
                break
            # charged even past max_pause_s without credit: the next updates' credit pays it back
            budget.spend(cfg.num_envs)
            # 2. One step of K arenas, epsilon from the learner's step (Sec. V).
            result = acting.step(policy, learner_step=policy.learner_step)
            epsilon = result.epsilon
            if result.transitions is not None:
                pending.append(result.transitions)
                pending_n += len(result.transitions)
            for episode in result.episodes:
                stats.episode(episode.episode_return, episode.success)
            stats.step(result.present, result.seen)
            # 3. Full batches to the replay; a batch shrinks with the actor's share of the
            # budget, so the run holds back at most budget_actors x publish_batch
            # transitions, as many as its budget's actors would (40 actors each holding
            # 256 starved the learner's rate limiter, which waited for them).
            if pending_n >= shared_batch(cfg.publish_batch, share):
                insert(Transitions.concat(pending))
                pending, pending_n = [], 0
            # 4. Stats about once a second.
            if stats_sink.due(cfg.stats_period_s):
                stats_sink.publish(last := record())
            if cfg.max_env_steps is not None and stats.env_steps >= cfg.max_env_steps:
                break
            if cfg.max_env_steps_per_s:  # throttle: leave the cores to the learner
                pace_s = cfg.num_envs / (cfg.max_env_steps_per_s * share)
                next_step_s = _pace(next_step_s + pace_s, stop)
        if (rest := acting.flush()) is not None:  # shorter returns, nothing acted is lost
            pending.append(rest)
        if pending:
            insert(Transitions.concat(pending))
        sink.flush(timeout_s=5.0)
        stats_sink.publish(last := record())
    finally:
        env.close()
    return last


def run_actor(
    settings: Settings,
    *,
    actor_index: int,
    actor_id: str,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Act in K arenas until ``stop`` (or SIGTERM/SIGINT, or ``actor.max_env_steps``).

    The shell around :func:`actor_loop`. Returns the last stats record. Experience goes to
    ``experience/<actor_id>``; weights come from the learner (``weights`` and
    ``weights/latest``) or, with ``actor.weights_path``, from a fixed file.
    """
    import functools

    from fusionrl.actors.pacing import ActorCount
    from fusionrl.core.keys import Keys, check_name
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer

    cfg = settings.actor
    check_name(actor_id, what="actor id")
    user = settings.zenoh.user
    if user is not None and user.startswith("actor-") and user != actor_id:
        # a per-actor user may put on its own experience/<id> only (fusionrl/app/security/): under
        # any other id the router would drop every message silently
        raise ValueError(f"actor id {actor_id!r} differs from its zenoh user {user!r}")
    stop = stop or threading.Event()
    stop_on_signals(stop)
    keys = Keys(settings.zenoh.run)
    with open_session(settings.zenoh) as session:
        # The token first, torch after: under load (40 actors on 2 cores) importing torch takes
        # many seconds, and `fusion scale` waits for the tokens.
        announcer = Announcer(session, keys, role="actor", ident=actor_id)
        peers = ActorCount(session, keys)
        from fusionrl.actors.weights_client import WeightsClient
        from fusionrl.arena.world import NUM_ACTIONS
        from fusionrl.models import weights as model_weights
        from fusionrl.replay.client import Inserter

        policy = NetworkPolicy(NUM_ACTIONS)
        inserter = Inserter(
            session,
            keys,
            actor_id=actor_id,
            queue_size=cfg.insert_queue,
            put_timeout_s=cfg.insert_timeout_s,
            unacked_messages=cfg.unacked_messages,
            ack_timeout_s=cfg.ack_timeout_s,
        )
        client: WeightsClient | None = None
        try:
            if not _wait_for_replay(session, keys, cfg.replay_wait_s, stop):
                log.warning(
                    "no replay alive after %.1f s: experience may be lost", cfg.replay_wait_s
                )
            if cfg.weights_path:
                policy.load(
                    model_weights.load(cfg.weights_path, expect_architecture=cfg.architecture),
                    source="file",
                )
            else:
                decode = functools.partial(
                    model_weights.from_bytes, expect_architecture=cfg.architecture
                )
                client = WeightsClient(
                    session, keys, decode=decode, poll_period_s=cfg.weights_poll_s
                )
                if not client.wait_first(cfg.weights_wait_s, stop):
                    log.warning(
                        "no weights on %s after %.1f s: acting randomly (version 0)",
                        keys.weights_latest,
                        cfg.weights_wait_s,
                    )

            def transport_stats() -> dict[str, Any]:
                rec: dict[str, Any] = {
                    "actor/policy_lag": client.policy_lag(policy.version) if client else 0
                }
                for name, value in inserter.stats().items():
                    rec[f"actor/insert_{name}"] = value
                return rec

            return actor_loop(
                settings,
                actor_index=actor_index,
                policy=policy,
                sink=inserter,
                weights=client,
                stats_sink=announcer,
                stop=stop,
                alive_actors=peers.count,
                extra_stats=transport_stats,
            )
        finally:
            inserter.flush(timeout_s=5.0)
            inserter.close()
            if client is not None:
                client.close()
            peers.close()
            announcer.close()


def bench_actor_loop(
    *, num_envs: int, seconds: float, architecture: str = "late-acc", epsilon: float = 0.1
) -> dict[str, Any]:
    """The actor's step without zenoh: env steps/s and the share of time per phase.

    Runs :class:`fusionrl.actors.acting.ActorStep` (one-step transitions, no guidance) with batched
    inference of a fresh ``architecture`` network and a fixed ``epsilon``, and encodes the
    transitions as the ``Inserter`` does; what is left out is only the put.
    """
    import torch

    from fusionrl.actors.acting import ActorStep
    from fusionrl.arena import VectorArena
    from fusionrl.arena.world import NUM_ACTIONS
    from fusionrl.core.config import ActorConfig
    from fusionrl.core.wire import KIND_EXPERIENCE, encode
    from fusionrl.models import make_q_network
    from fusionrl.models import weights as model_weights

    torch.set_num_threads(1)
    cfg = ActorConfig(num_envs=num_envs, policy="greedy", greedy_epsilon=epsilon)
    env = VectorArena(num_envs, seed=0)
    acting = ActorStep(env, cfg, gamma=0.99, rng=np.random.default_rng(0), episode_block=0)
    acting.reset(seed=0)
    policy = NetworkPolicy(NUM_ACTIONS)
    net = make_q_network(architecture, seed=0)
    data = model_weights.to_bytes(net, architecture=architecture, version=1, learner_step=0)
    policy.load(model_weights.from_bytes(data), source="bench")
    encode_s = 0.0
    pending: list[Transitions] = []
    env_steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        result = acting.step(policy, learner_step=0)
        if result.transitions is not None:
            pending.append(result.transitions)
        env_steps += result.env_steps
        t0 = time.perf_counter()
        if sum(len(p) for p in pending) >= 256:
            encode(Transitions.concat(pending), kind=KIND_EXPERIENCE, sender="bench", seq=0)
            pending = []
        encode_s += time.perf_counter() - t0
    elapsed = time.perf_counter() - start
    env.close()
    phases = {**acting.seconds.as_dict(), "encode": encode_s}
    return {
        "num_envs": num_envs,
        "architecture": architecture,
        "seconds": round(elapsed, 3),
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / elapsed,
        "share": {k: round(v / elapsed, 3) for k, v in phases.items()},
    }
