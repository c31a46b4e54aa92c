"""The actor's step and loop without zenoh: in-memory experience sink, weights source, stats.

``fusionrl.actors.actor.actor_loop`` is the loop ``fusion actor`` runs; here it takes stand-ins for
the seams of ``fusionrl/core/seams.py``. ``fusionrl.actors.acting.ActorStep`` is the step the loop,
the probe and ``fusion bench actor`` share.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from fusionrl.actors.acting import ActorStep, NetworkPolicy
from fusionrl.actors.actor import actor_loop
from fusionrl.arena import VectorArena
from fusionrl.core.config import load_settings
from fusionrl.core.seams import ExperienceSink, StatsSink, WeightsSource
from fusionrl.core.spec import NUM_ACTIONS
from fusionrl.core.wire import Transitions
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights


class Sink:
    def __init__(self) -> None:
        self.batches: list[Transitions] = []
        self.flushed = 0

    def insert(self, t: Transitions) -> None:
        self.batches.append(t)

    def flush(self, timeout_s: float = 10.0) -> bool:
        self.flushed += 1
        return True


class OneVersion:
    """A learner that published once: version ``version`` at ``learner_step``."""

    def __init__(self, *, version: int, learner_step: int) -> None:
        data = model_weights.to_bytes(
            make_q_network("late-acc", seed=0),
            architecture="late-acc",
            version=version,
            learner_step=learner_step,
        )
        self._pending: Any = model_weights.from_bytes(data)
        self.taken = 0

    def take(self) -> tuple[Any, str] | None:
        new, self._pending = self._pending, None
        if new is None:
            return None
        self.taken += 1
        return new, "subscriber"

    def wait_fresh(self, timeout_s: float) -> bool:
        return False


class Stats:
    def __init__(self) -> None:
        self.records: list[dict[str, Any]] = []

    def due(self, period_s: float) -> bool:
        return False

    def publish(self, record: dict[str, Any]) -> None:
        self.records.append(record)


def _settings(**actor: Any) -> Any:
    base = {
        "num_envs": 4,
        "max_env_steps": 200,
        "publish_batch": 32,
        "n_step": 3,
        "guided_episode_p": 0.5,
        "epsilon_decay_updates": 100.0,
    }
    return load_settings(overrides={"actor": {**base, **actor}})


def test_the_stand_ins_are_the_seams() -> None:
    assert isinstance(Sink(), ExperienceSink)
    assert isinstance(OneVersion(version=1, learner_step=0), WeightsSource)
    assert isinstance(Stats(), StatsSink)


def test_the_loop_puts_every_step_it_acted_with_the_weights_it_took() -> None:
    sink, weights, stats = Sink(), OneVersion(version=3, learner_step=50), Stats()
    last = actor_loop(
        _settings(),
        actor_index=0,
        policy=NetworkPolicy(NUM_ACTIONS),
        sink=sink,
        weights=weights,
        stats_sink=stats,
        stop=threading.Event(),
    )
    rows = Transitions.concat(sink.batches)
    # n-step returns emit one row per env step taken, the pending ones at the end (flush)
    assert len(rows) == 200 == last["actor/env_steps"]
    assert set(rows.weights_version.tolist()) == {3} and weights.taken == 1
    assert rows.bootstrap_steps.max() == 3 and rows.bootstrap_steps.min() >= 1
    assert all(len(b) >= 32 for b in sink.batches[:-1])  # full batches, the rest at the end
    assert sink.flushed == 1 and stats.records[-1] == last
    # half the episodes guided: the controller's own actions come marked as demonstrations
    assert rows.demo is not None and 0 < int(rows.demo.sum()) < len(rows)
    # epsilon is the annealing's at the learner step the weights came from (Sec. V)
    assert last["actor/epsilon"] == pytest.approx(max(0.1, np.exp(-50 / 100.0)))
    assert last["actor/learner_step"] == 50 and last["actor/acting_randomly"] is False


def test_a_fixed_policy_is_acted_with_as_given() -> None:
    policy = NetworkPolicy(NUM_ACTIONS)
    source = OneVersion(version=7, learner_step=0)
    loaded = source.take()
    assert loaded is not None
    policy.load(loaded[0], source="file")
    sink = Sink()
    last = actor_loop(
        _settings(policy="greedy", greedy_epsilon=0.0, max_env_steps=40),
        actor_index=1,
        policy=policy,
        sink=sink,
        weights=None,
        stats_sink=Stats(),
        stop=threading.Event(),
    )
    rows = Transitions.concat(sink.batches)
    assert set(rows.weights_version.tolist()) == {7} and last["actor/weights_source"] == "file"
    assert last["actor/epsilon"] == 0.0
    assert set((rows.episode_id >> np.uint64(40)).tolist()) == {1}  # the actor's own ids


def test_the_step_hides_sensors_from_the_policy_only() -> None:
    cfg = _settings(hide_remote_p=1.0, guided_episode_p=0.0, n_step=1).actor
    seen: list[np.ndarray] = []

    class Recording(NetworkPolicy):
        def act(self, obs: Any, epsilon: float, rng: np.random.Generator) -> np.ndarray:
            seen.append(np.asarray(obs["present"]).copy())
            return super().act(obs, epsilon, rng)

    env = VectorArena(4, seed=0)
    step = ActorStep(env, cfg, gamma=0.9, rng=np.random.default_rng(0), episode_block=0)
    step.reset(seed=0)
    result = step.step(Recording(NUM_ACTIONS), learner_step=0)
    env.close()
    assert result.epsilon == 1.0  # no weights yet: uniform actions
    assert not seen[0][:, 1:].any() and seen[0][:, 0].all()  # the corners hidden, own lidar on
    assert result.transitions is not None and len(result.transitions) == 4
    # the experience keeps what was recorded: a teacher labels it with every sensor (Eq. 3)
    np.testing.assert_array_equal(result.transitions.present, result.present)
    assert result.present[:, 1:].any()


def test_the_step_is_repeatable_for_a_seed() -> None:
    def run() -> Transitions:
        cfg = _settings().actor
        env = VectorArena(4, seed=3)
        step = ActorStep(env, cfg, gamma=0.9, rng=np.random.default_rng(3), episode_block=0)
        step.reset(seed=3)
        out = []
        for _ in range(60):
            result = step.step(NetworkPolicy(NUM_ACTIONS), learner_step=0)
            if result.transitions is not None:
                out.append(result.transitions)
        env.close()
        return Transitions.concat(out)

    a, b = run(), run()
    np.testing.assert_array_equal(a.action, b.action)
    np.testing.assert_array_equal(a.reward, b.reward)
    np.testing.assert_array_equal(a.scans_mm, b.scans_mm)


def test_the_actor_bench_times_the_step() -> None:
    from fusionrl.actors.actor import bench_actor_loop

    case = bench_actor_loop(num_envs=2, seconds=0.2)
    assert case["env_steps"] > 0 and case["env_steps"] % 2 == 0
    assert set(case["share"]) == {"act", "env_step", "assemble", "encode"}
    assert 0.0 < sum(case["share"].values()) <= 1.01  # each share rounded to 0.001


def test_the_step_rescues_a_looping_policy_and_marks_the_rescue_as_demonstrations() -> None:
    """actor.guided_rescue_steps through the shipped step: a policy that steps forward and back
    is taken over after W steps, and from then on its arenas' transitions are demonstrations."""
    cfg = _settings(guided_episode_p=0.0, guided_rescue_steps=6, guided_epsilon=0.0, n_step=1).actor
    t = [0]

    class Looping(NetworkPolicy):
        def act(self, obs: Any, epsilon: float, rng: np.random.Generator) -> np.ndarray:
            t[0] += 1
            return np.full(len(obs["present"]), t[0] % 2, dtype=np.int64)  # forward, backward

    env = VectorArena(4, seed=0)
    step = ActorStep(env, cfg, gamma=0.9, rng=np.random.default_rng(0), episode_block=0)
    step.reset(seed=0)
    marks, ended = [], np.zeros(4, bool)
    for i in range(12):
        result = step.step(Looping(NUM_ACTIONS), learner_step=0)
        assert result.transitions is not None
        demo = np.asarray(result.transitions.demo, bool)
        if i < 6:  # the policy's own first W steps
            assert not demo.any()
        else:  # the controller's after the rescue, until the episode ends (a grip)
            marks.append(demo[~ended])
        ended |= np.asarray(result.transitions.terminated, bool)
    env.close()
    assert np.concatenate(marks).all() and len(np.concatenate(marks)) > 12
    assert step.guide.rescues == 4
