"""The actor process: K arenas, batched epsilon-greedy inference, experience to the replay.

One loop (:func:`run_actor`) reads top to bottom: take the newest weights if any arrived, pick
K actions with one forward pass, step the K arenas of a :class:`actors.arena.VectorArena`, turn
the step into K transitions, push full batches to ``experience/<actor_id>``, publish stats
about once a second. The helpers above it are pure (numpy only) and unit-tested.

The vector env autoresets in SAME_STEP mode: when arena i ends at a step, ``obs[i]`` is already
the first observation of its next episode, so the successor s' of that transition is
``info["final_obs"][i]``, never ``obs[i]``. ``terminated`` (a successful grip: no bootstrap; a
collision costs -1 but does not end the episode) and ``truncated`` (the 100-step limit of
Sec. V: bootstrap) travel separately.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from fusion.config import Settings
from fusion.lifecycle import stop_on_signals
from fusion.wire import Transitions, scans_to_mm

__all__ = [
    "ActorStats",
    "EpisodeBook",
    "assemble_transitions",
    "ended_values",
    "run_actor",
    "successor_obs",
]

log = logging.getLogger(__name__)

# Episode ids are actor_index << 40 | counter, unique across actors (docs/architecture.md,
# "Message rules").
# The counter starts at a block derived from the wall clock, so a restarted actor with the same
# index does not reuse its predecessor's ids (2**20 episodes per second of earlier runtime).
_EPISODE_INDEX_SHIFT = 40
_EPISODE_BLOCK_SHIFT = 20


def successor_obs(
    next_obs: Mapping[str, np.ndarray], info: Mapping[str, Any]
) -> dict[str, np.ndarray]:
    """s' of each env: ``next_obs`` with rows of ended envs replaced by ``info["final_obs"]``.

    Accepts the contract's form (``final_obs`` a dict of (K, ...) arrays, rows valid where
    ``info["_final_obs"]``) and Gymnasium's SyncVectorEnv form (an object array of per-env dicts).
    """
    out = {k: np.array(v, copy=True) for k, v in next_obs.items()}
    if "final_obs" not in info:
        return out
    mask = np.asarray(info.get("_final_obs", np.zeros(len(out["scans"]), bool)), dtype=bool)
    final = info["final_obs"]
    for i in np.flatnonzero(mask):
        for key in out:
            if isinstance(final, Mapping):
                out[key][i] = np.asarray(final[key])[i]
            else:
                out[key][i] = np.asarray(final[i][key])
    return out


def ended_values(
    info: Mapping[str, Any], key: str, ended: np.ndarray, default: float = 0.0
) -> np.ndarray:
    """Per-env ``key`` at the final step of ended envs (``final_info`` first, then ``info``)."""
    values = np.full(ended.shape[0], default, dtype=np.float64)
    final_info = info.get("final_info")
    if isinstance(final_info, Mapping) and key in final_info:
        source = np.asarray(final_info[key], dtype=np.float64)
    elif key in info:
        source = np.asarray(info[key], dtype=np.float64)
    else:
        return values
    values[ended] = source[ended]
    return values


def assemble_transitions(
    obs: Mapping[str, np.ndarray],
    actions: np.ndarray,
    reward: np.ndarray,
    next_obs: Mapping[str, np.ndarray],
    terminated: np.ndarray,
    truncated: np.ndarray,
    *,
    weights_version: int,
    episode_ids: np.ndarray,
    episode_steps: np.ndarray,
) -> Transitions:
    """K transitions (s, a, r, s', terminated, truncated) of one vector step, on the wire's dtypes.

    ``next_obs`` must already be the successor (see :func:`successor_obs`). Scans go from
    metres to uint16 millimetres here (the wire and the replay store millimetres).
    """
    k = int(np.asarray(actions).shape[0])
    return Transitions(
        scans_mm=scans_to_mm(obs["scans"]),
        present=np.asarray(obs["present"]).astype(bool),
        action=np.asarray(actions, dtype=np.uint8),
        reward=np.asarray(reward, dtype=np.float32),
        next_scans_mm=scans_to_mm(next_obs["scans"]),
        next_present=np.asarray(next_obs["present"]).astype(bool),
        terminated=np.asarray(terminated, dtype=bool),
        truncated=np.asarray(truncated, dtype=bool),
        weights_version=np.full(k, weights_version, dtype=np.uint32),
        episode_id=np.asarray(episode_ids, dtype=np.uint64).copy(),
        episode_step=np.asarray(episode_steps, dtype=np.uint16).copy(),
        bootstrap_steps=np.ones(k, dtype=np.uint8),
    )


class EpisodeBook:
    """Per-env episode ids, step counters and returns; hands out a new id when an episode ends."""

    def __init__(self, num_envs: int, *, actor_index: int, block: int | None = None) -> None:
        if not 0 <= actor_index < (1 << 23):
            raise ValueError(f"actor_index must be in 0..{(1 << 23) - 1}, got {actor_index}")
        if block is None:
            block = int(time.time()) % (1 << (_EPISODE_INDEX_SHIFT - _EPISODE_BLOCK_SHIFT))
        self._next = (actor_index << _EPISODE_INDEX_SHIFT) | (block << _EPISODE_BLOCK_SHIFT)
        self.ids = np.arange(self._next, self._next + num_envs, dtype=np.uint64)
        self._next += num_envs
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.returns = np.zeros(num_envs, dtype=np.float64)

    def advance(self, reward: np.ndarray, ended: np.ndarray) -> list[tuple[float, int]]:
        """Account one step; returns (return, length) of each episode that just ended."""
        self.returns += reward
        self.steps += 1
        finished = [(float(self.returns[i]), int(self.steps[i])) for i in np.flatnonzero(ended)]
        for i in np.flatnonzero(ended):
            self.ids[i] = self._next
            self._next += 1
            self.steps[i] = 0
            self.returns[i] = 0.0
        return finished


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


class _Policy:
    """The network the loop acts with, its weights version and the learner step it came from.

    Version 0 and no network: act uniformly at random (no weights have arrived yet).
    """

    def __init__(self, num_actions: int) -> None:
        self.num_actions = num_actions
        self.net: Any = None
        self.architecture: str | None = None
        self.version = 0
        self.learner_step = 0
        self.source = "none"

    def load(self, loaded: Any, *, source: str) -> None:
        from models import weights as model_weights

        if self.net is not None and loaded.architecture == self.architecture:
            self.net.load_state_dict(loaded.state_dict)
        else:
            self.net = model_weights.build(loaded)
            self.architecture = loaded.architecture
        self.net.eval()
        self.version = int(loaded.version)
        self.learner_step = int(loaded.learner_step)
        self.source = source

    def act(
        self, obs: Mapping[str, np.ndarray], epsilon: float, rng: np.random.Generator
    ) -> np.ndarray:
        from actors.exploration import epsilon_greedy
        from models.policy import q_values

        k = int(np.asarray(obs["scans"]).shape[0])
        if self.net is None:
            return rng.integers(0, self.num_actions, size=k, dtype=np.int64)
        q = q_values(self.net, obs["scans"], obs["present"])
        return epsilon_greedy(q, epsilon, rng, num_actions=self.num_actions)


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


def run_actor(
    settings: Settings,
    *,
    actor_index: int,
    actor_id: str,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Act in K arenas until ``stop`` (or SIGTERM/SIGINT, or ``actor.max_env_steps``).

    Returns the last stats record. Experience goes to ``experience/<actor_id>``; weights come
    from the learner (``weights`` and ``weights/latest``) or, with ``actor.weights_path``, from a
    fixed file (a teacher generating refinement data, Sec. V-C).
    """
    import functools

    from actors.pacing import ActorCount, ExperienceBudget, share_of, shared_batch
    from fusion.keys import Keys, check_name
    from fusion.session import open_session
    from fusion.stats import Announcer

    cfg = settings.actor
    check_name(actor_id, what="actor id")
    user = settings.zenoh.user
    if user is not None and user.startswith("actor-") and user != actor_id:
        # a per-actor user may put on its own experience/<id> only (app/security.py): under any
        # other id the router would drop every message silently
        raise ValueError(f"actor id {actor_id!r} differs from its zenoh user {user!r}")
    stop = stop or threading.Event()
    stop_on_signals(stop)
    keys = Keys(settings.zenoh.run)
    record: dict[str, Any] = {}
    with open_session(settings.zenoh) as session:
        # The token first, torch after: under load (40 actors on 2 cores) importing torch takes
        # many seconds, and `fusion scale` waits for the tokens.
        announcer = Announcer(session, keys, role="actor", ident=actor_id)
        peers = ActorCount(session, keys)
        import torch

        from actors.arena import VectorArena
        from actors.arena.world import NUM_ACTIONS
        from actors.exploration import SensorHiding, schedule_from_config
        from actors.guide import Guide
        from actors.nstep import NStepReturns
        from actors.weights_client import WeightsClient
        from models import weights as model_weights
        from replay.client import BackPressureTimeout, Inserter

        # One thread: several processes share the cores; the speed comes from batching K arenas.
        torch.set_num_threads(1)
        seed = cfg.seed + actor_index
        rng = np.random.default_rng(seed)
        schedule = schedule_from_config(cfg, actor_index=actor_index)
        env = VectorArena(cfg.num_envs, config=settings.arena, seed=seed)
        book = EpisodeBook(cfg.num_envs, actor_index=actor_index)
        returns = NStepReturns(cfg.num_envs, n=cfg.n_step, gamma=settings.learner.gamma)
        guide = Guide.from_config(cfg.num_envs, cfg, rng)
        hiding = SensorHiding(cfg.num_envs, p=cfg.hide_remote_p, rng=rng)
        stats = ActorStats()
        policy = _Policy(NUM_ACTIONS)
        budget = ExperienceBudget(
            env_steps_per_update=cfg.env_steps_per_update, warmup_env_steps=cfg.warmup_env_steps
        )
        inserter = Inserter(
            session,
            keys,
            actor_id=actor_id,
            queue_size=cfg.insert_queue,
            put_timeout_s=cfg.insert_timeout_s,
            unacked_messages=cfg.unacked_messages,
            ack_timeout_s=cfg.ack_timeout_s,
        )
        if not _wait_for_replay(session, keys, cfg.replay_wait_s, stop):
            log.warning("no replay alive after %.1f s: experience may be lost", cfg.replay_wait_s)
        client: WeightsClient | None = None
        if cfg.weights_path:
            policy.load(
                model_weights.load(cfg.weights_path, expect_architecture=cfg.architecture),
                source="file",
            )
        else:
            decode = functools.partial(
                model_weights.from_bytes, expect_architecture=cfg.architecture
            )
            client = WeightsClient(session, keys, decode=decode, poll_period_s=cfg.weights_poll_s)
            if not client.wait_first(cfg.weights_wait_s, stop):
                log.warning(
                    "no weights on %s after %.1f s: acting randomly (version 0)",
                    keys.weights_latest,
                    cfg.weights_wait_s,
                )

        def insert(batch: Transitions) -> None:
            while True:  # BLOCK semantics: a slow replay slows us down, we do not drop data
                try:
                    inserter.insert(batch)
                    return
                except BackPressureTimeout:
                    log.warning("replay is not draining experience; retrying the batch")
                    if stop.is_set():
                        return

        def announce(share: float) -> dict[str, Any]:
            rec = _stats_record(stats, policy, client, epsilon, inserter)
            rec["actor/guided_share"] = round(guide.share(), 4)
            rec["actor/budget_share"] = round(share, 4)
            announcer.publish(rec)
            return rec

        try:
            obs, _info = env.reset(seed=seed)
            guide.new_episodes(np.arange(cfg.num_envs), *env.poses(), learner_step=0)
            pending: list[Transitions] = []
            pending_n = 0
            next_step_s = time.monotonic()
            epsilon = 1.0
            while not stop.is_set():
                # 1. Newest weights, if any arrived since the last step (never waits). Paced
                # to learning, the actor sleeps here until the learner's progress earns it
                # credit, at most max_pause_s; with budget_actors its share of the run's budget
                # shrinks as actors join (actors/pacing.py).
                share = share_of(cfg.budget_actors, peers.count())
                if client is not None and (new := client.take()) is not None:
                    policy.load(new[0], source=new[1])
                paused_s = 0.0
                while client is not None and not stop.is_set() and paused_s < cfg.max_pause_s:
                    budget.advance(policy.learner_step if policy.version else None, share)
                    if budget.allows(cfg.num_envs):
                        break
                    t_wait = time.monotonic()
                    client.wait_fresh(min(0.25, cfg.max_pause_s - paused_s))
                    paused_s += time.monotonic() - t_wait
                    stats.paused_s += time.monotonic() - t_wait
                    if (new := client.take()) is not None:
                        policy.load(new[0], source=new[1])
                    if announcer.due(cfg.stats_period_s):  # waiting is no reason to go silent
                        record = announce(share)
                if stop.is_set():  # stopped while waiting: no step beyond the budget
                    break
                budget.spend(cfg.num_envs)
                # 2. One batched forward pass, epsilon from the learner's step (Sec. V).
                epsilon = schedule(policy.learner_step) if policy.net is not None else 1.0
                seen = {**obs, "present": hiding.apply(obs["present"])} if hiding.enabled else obs
                actions = policy.act(seen, epsilon, rng)
                if guide.enabled:  # guided episodes: the scripted controller's actions
                    actions = guide.override(actions, env.poses()[0])
                # 3. Step K arenas; ended ones have already reset (SAME_STEP).
                next_obs, reward, terminated, truncated, info = env.step(actions)
                ended = np.asarray(terminated, bool) | np.asarray(truncated, bool)
                hiding.new_episodes(np.flatnonzero(ended))
                if guide.enabled:
                    guide.observe(actions, info["collision"])
                    if ended.any():
                        guide.new_episodes(
                            np.flatnonzero(ended), *env.poses(), learner_step=policy.learner_step
                        )
                one_step = assemble_transitions(
                    obs,
                    actions,
                    reward,
                    successor_obs(next_obs, info),
                    terminated,
                    truncated,
                    weights_version=policy.version,
                    episode_ids=book.ids,
                    episode_steps=book.steps,
                )
                if (complete := returns.push(one_step)) is not None:  # n-step rows now complete
                    pending.append(complete)
                    pending_n += len(complete)
                successes = ended_values(info, "success", ended)
                for (ret, _length), i in zip(
                    book.advance(reward, ended), np.flatnonzero(ended), strict=True
                ):
                    stats.episode(ret, bool(successes[i]))
                stats.step(np.asarray(obs["present"]).astype(bool), np.asarray(seen["present"]))
                obs = next_obs
                # 4. Full batches to the replay; a batch shrinks with the actor's share of the
                # budget, so the run holds back at most budget_actors x publish_batch
                # transitions, as many as its budget's actors would: 40 actors each holding
                # 256 starved the learner's rate limiter, which waited for them (issue 13).
                if pending_n >= shared_batch(cfg.publish_batch, share):
                    insert(Transitions.concat(pending))
                    pending, pending_n = [], 0
                # 5. Stats about once a second.
                if announcer.due(cfg.stats_period_s):
                    record = announce(share)
                if cfg.max_env_steps is not None and stats.env_steps >= cfg.max_env_steps:
                    break
                if cfg.max_env_steps_per_s:  # throttle: leave the cores to the learner
                    pace_s = cfg.num_envs / (cfg.max_env_steps_per_s * share)
                    next_step_s = _pace(next_step_s + pace_s, stop)
            if (rest := returns.flush()) is not None:  # shorter returns, nothing acted is lost
                pending.append(rest)
            if pending:
                insert(Transitions.concat(pending))
            record = _stats_record(stats, policy, client, epsilon, inserter)
            announcer.publish(record)
        finally:
            inserter.flush(timeout_s=5.0)
            inserter.close()
            if client is not None:
                client.close()
            peers.close()
            announcer.close()
            env.close()
    return record


def _stats_record(
    stats: ActorStats,
    policy: _Policy,
    client: Any,
    epsilon: float,
    inserter: Any,
) -> dict[str, Any]:
    rec = stats.record()
    rec.update(
        {
            "actor/epsilon": epsilon,
            "actor/weights_version": policy.version,
            "actor/learner_step": policy.learner_step,
            "actor/policy_lag": client.policy_lag(policy.version) if client is not None else 0,
            "actor/weights_source": policy.source,
            "actor/acting_randomly": policy.net is None,
        }
    )
    for name, value in inserter.stats().items():
        rec[f"actor/insert_{name}"] = value
    return rec


def bench_actor_loop(
    *, num_envs: int, seconds: float, architecture: str = "late-acc", epsilon: float = 0.1
) -> dict[str, Any]:
    """The actor's loop without zenoh: env steps/s and the share of time per phase.

    Steps K arenas with batched inference of a fresh ``architecture`` network, assembles and
    encodes the transitions as :func:`run_actor` does; what is left out is only the put.
    """
    import torch

    from actors.arena import VectorArena
    from actors.arena.world import NUM_ACTIONS
    from fusion.wire import KIND_EXPERIENCE, encode
    from models import make_q_network
    from models import weights as model_weights

    torch.set_num_threads(1)
    env = VectorArena(num_envs, seed=0)
    obs, _ = env.reset(seed=0)
    policy = _Policy(NUM_ACTIONS)
    net = make_q_network(architecture, seed=0)
    data = model_weights.to_bytes(net, architecture=architecture, version=1, learner_step=0)
    policy.load(model_weights.from_bytes(data), source="bench")
    rng = np.random.default_rng(0)
    book = EpisodeBook(num_envs, actor_index=0, block=0)
    phases = {"act": 0.0, "env_step": 0.0, "assemble": 0.0, "encode": 0.0}
    pending: list[Transitions] = []
    env_steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        actions = policy.act(obs, epsilon, rng)
        t1 = time.perf_counter()
        next_obs, reward, terminated, truncated, info = env.step(actions)
        t2 = time.perf_counter()
        pending.append(assemble_transitions(
            obs, actions, reward, successor_obs(next_obs, info), terminated, truncated,
            weights_version=1, episode_ids=book.ids, episode_steps=book.steps,
        ))  # fmt: skip
        book.advance(reward, np.asarray(terminated) | np.asarray(truncated))
        obs = next_obs
        env_steps += num_envs
        t3 = time.perf_counter()
        if sum(len(p) for p in pending) >= 256:
            encode(Transitions.concat(pending), kind=KIND_EXPERIENCE, sender="bench", seq=0)
            pending = []
        t4 = time.perf_counter()
        for name, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            phases[name] += dt
    elapsed = time.perf_counter() - start
    env.close()
    return {
        "num_envs": num_envs,
        "architecture": architecture,
        "seconds": round(elapsed, 3),
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / elapsed,
        "share": {k: round(v / elapsed, 3) for k, v in phases.items()},
    }
