"""The actor's pure logic: SAME_STEP transitions, episode bookkeeping, stats, weights client.

The successor logic is checked here against a fake env; with the real VectorArena and the real
actor loop (what actors put into a real replay) in tests/integration/test_actor_experience.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from fusionrl.actors.acting import (
    EpisodeBook,
    assemble_transitions,
    ended_values,
    successor_obs,
)
from fusionrl.actors.actor import ActorStats
from fusionrl.actors.weights_client import WeightsClient
from fusionrl.core.keys import Keys
from fusionrl.core.wire import KIND_EXPERIENCE, decode, encode


class FakeSameStepEnv:
    """K envs whose scans encode (episode number, step) in metres; env i ends after 2 + i steps.

    Ends alternate between terminated and truncated. Autoreset is SAME_STEP: the obs returned
    for an ended env is the next episode's first; the last one is in info["final_obs"].
    """

    def __init__(self, k: int) -> None:
        self.k = k
        self.episode = np.arange(k, dtype=np.float64)
        self.t = np.zeros(k, dtype=np.int64)
        self.ends = 0

    def _obs(self) -> dict[str, np.ndarray]:
        scans = np.zeros((self.k, 3, 128), np.float32)
        scans[:, 0, 0] = self.episode * 0.01  # 10 mm per episode number
        scans[:, 0, 1] = self.t * 0.01
        present = np.ones((self.k, 3), np.int8)
        present[:, 2] = self.t % 2  # sensor 2 drops out on even steps
        return {"scans": scans, "present": present}

    def reset(self) -> dict[str, np.ndarray]:
        return self._obs()

    def step(self, actions: np.ndarray) -> tuple[Any, ...]:
        self.t += 1
        ended = self.t >= 2 + np.arange(self.k)
        last = self._obs()
        term = ended & (self.ends % 2 == 0)
        trunc = ended & ~term
        reward = -0.1 * self.t.astype(np.float32)
        info: dict[str, Any] = {"success": term.copy()}
        if ended.any():
            info["final_obs"] = {k: v.copy() for k, v in last.items()}
            info["_final_obs"] = ended.copy()
            self.ends += 1
            self.episode[ended] += self.k  # unique across envs
            self.t[ended] = 0
        return self._obs(), reward, term, trunc, info


def test_same_step_successor_is_final_obs_for_ended_envs() -> None:
    env = FakeSameStepEnv(3)
    book = EpisodeBook(3, actor_index=5, block=0)
    obs = env.reset()
    seen: list[Any] = []
    for _ in range(6):
        actions = np.array([0, 1, 2])
        next_obs, r, term, trunc, info = env.step(actions)
        t = assemble_transitions(
            obs,
            actions,
            r,
            successor_obs(next_obs, info),
            term,
            trunc,
            weights_version=7,
            episode_ids=book.ids,
            episode_steps=book.steps,
        )
        book.advance(r, term | trunc)
        seen.append(t)
        obs = next_obs
    for t in seen:
        # Within one transition s and s' always belong to the same episode, one step apart.
        np.testing.assert_array_equal(t.scans_mm[:, 0, 0], t.next_scans_mm[:, 0, 0])
        np.testing.assert_array_equal(t.next_scans_mm[:, 0, 1] - t.scans_mm[:, 0, 1], 10)
        np.testing.assert_array_equal(t.episode_step * 10, t.scans_mm[:, 0, 1])
        assert (t.weights_version == 7).all()
    # Env 0 ends every 2 steps: its transitions 1, 3, 5 are ends, alternately terminated/truncated.
    flags = [(bool(t.terminated[0]), bool(t.truncated[0])) for t in seen]
    assert [f != (False, False) for f in flags] == [False, True] * 3
    # Episode ids: actor 5 in the top bits; a new id after each end; steps restart at 0.
    ids0 = [int(t.episode_id[0]) for t in seen]
    assert all(i >> 40 == 5 for i in ids0)
    assert ids0[0] == ids0[1] != ids0[2] == ids0[3] != ids0[4]
    # One id per (env, episode) pair, and the same pairs as the fake's own episode numbers.
    pairs = {(int(t.episode_id[j]), int(t.scans_mm[j, 0, 0])) for t in seen for j in range(3)}
    assert len({p[0] for p in pairs}) == len({p[1] for p in pairs}) == len(pairs)


def test_successor_obs_accepts_gymnasium_object_array() -> None:
    next_obs = {"scans": np.zeros((2, 3, 128), np.float32), "present": np.ones((2, 3), bool)}
    final = np.empty(2, dtype=object)
    final[1] = {"scans": np.full((3, 128), 2.0, np.float32), "present": np.array([1, 0, 0], bool)}
    out = successor_obs(next_obs, {"final_obs": final, "_final_obs": np.array([False, True])})
    assert out["scans"][0].max() == 0.0 and out["scans"][1].min() == 2.0
    assert out["present"][1].tolist() == [True, False, False]
    assert next_obs["scans"][1].max() == 0.0  # the input is not modified
    plain = successor_obs(next_obs, {})
    np.testing.assert_array_equal(plain["scans"], next_obs["scans"])


def test_assembled_transitions_survive_the_wire() -> None:
    k = 4
    obs = {"scans": np.full((k, 3, 128), 1.2345, np.float32), "present": np.ones((k, 3), np.int8)}
    nxt = {"scans": np.full((k, 3, 128), 9.0, np.float32), "present": np.zeros((k, 3), bool)}
    t = assemble_transitions(
        obs,
        np.array([0, 6, 3, 1]),
        np.array([-1, 0, -0.5, -0.25]),
        nxt,
        np.array([True, False, False, False]),
        np.array([False, True, False, False]),
        weights_version=3,
        episode_ids=np.array([1, 2, 3, 1 << 45], np.uint64),
        episode_steps=np.array([0, 99, 5, 7]),
    )
    assert t.scans_mm[0, 0, 0] == 1234 or t.scans_mm[0, 0, 0] == 1235
    assert t.next_scans_mm.max() == 5600  # clipped to the URG-04LX range
    _, back = decode(encode(t, kind=KIND_EXPERIENCE, sender="a", seq=0))
    np.testing.assert_array_equal(back.action, [0, 6, 3, 1])
    np.testing.assert_array_equal(back.terminated, [True, False, False, False])
    np.testing.assert_array_equal(back.truncated, [False, True, False, False])
    assert int(back.episode_id[3]) == 1 << 45 and back.present.dtype == np.bool_


def test_episode_book_returns_and_unique_ids() -> None:
    book = EpisodeBook(2, actor_index=1, block=3)
    first = book.ids.copy()
    assert book.advance(np.array([-1.0, -0.5]), np.array([False, False])) == []
    done = book.advance(np.array([-1.0, -0.5]), np.array([False, True]))
    assert done == [(-1.0, 2)]
    assert book.ids[0] == first[0] and book.ids[1] not in first
    assert book.steps.tolist() == [2, 0] and book.returns.tolist() == [-2.0, 0.0]
    other = EpisodeBook(2, actor_index=2, block=3)
    assert not set(other.ids.tolist()) & set(first.tolist())
    with pytest.raises(ValueError, match="actor_index"):
        EpisodeBook(1, actor_index=-1)


def test_ended_values_prefers_final_info() -> None:
    ended = np.array([True, False, True])
    info = {"success": np.array([0, 1, 0]), "final_info": {"success": np.array([1, 0, 0])}}
    assert ended_values(info, "success", ended).tolist() == [1.0, 0.0, 0.0]
    assert ended_values({"success": np.array([1, 1, 1])}, "success", ended).tolist() == [1, 0, 1]
    assert ended_values({}, "success", ended).tolist() == [0, 0, 0]


def test_actor_stats_record() -> None:
    stats = ActorStats()
    stats.step(np.array([[1, 1, 0], [1, 0, 0]], bool))
    stats.episode(-2.0, False)
    stats.episode(-1.0, True)
    rec = stats.record()
    assert rec["actor/env_steps"] == 2 and rec["actor/episodes"] == 2
    assert rec["actor/mean_return"] == -1.5 and rec["actor/success_rate"] == 0.5
    assert rec["actor/sensor_present"] == [1.0, 0.5, 0.0]
    assert rec["actor/env_steps_per_s"] > 0
    empty = ActorStats().record()
    assert empty["actor/mean_return"] is None and empty["actor/sensor_present"] == [0.0] * 3


# ---- the weights client against a fake zenoh session -----------------------------------------
@dataclass
class FakeWeights:
    version: int
    learner_step: int


class FakeSession:
    def __init__(self) -> None:
        self.latest: bytes | None = None
        self.callback: Any = None
        self.gets = 0

    def declare_subscriber(self, key: str, callback: Any) -> Any:
        self.callback = callback
        return self

    def undeclare(self) -> None:
        self.callback = None

    def get(self, key: str, timeout: float) -> list[Any]:
        self.gets += 1
        if self.latest is None:
            return []
        payload = type("P", (), {"to_bytes": lambda _s, d=self.latest: d})()
        return [type("R", (), {"ok": type("S", (), {"payload": payload})()})()]


def fake_decode(data: bytes) -> FakeWeights:
    if not data.startswith(b"v"):
        raise ValueError("not weights")
    version, step = data[1:].split(b":")
    return FakeWeights(int(version), int(step))


def test_weights_client_keeps_newest_and_reports_lag() -> None:
    session = FakeSession()
    client = WeightsClient(session, Keys("t"), decode=fake_decode, poll_period_s=60.0)
    try:
        assert client.take() is None and client.newest_version == 0
        assert not client.wait_first(0.05)  # no learner: gives up after the timeout
        session.latest = b"v2:200"
        assert client.wait_first(1.0)  # found through weights/latest
        got, source = client.take()
        assert (got.version, got.learner_step, source) == (2, 200, "latest")
        assert client.take() is None  # handed out once
        assert client.offer(b"v5:500") and not client.offer(b"v4:400")  # older loses
        assert not client.offer(b"garbage") and client.rejected == 1
        assert client.policy_lag(2) == 3 and client.newest_learner_step == 500
        assert client.take()[0].version == 5 and client.policy_lag(5) == 0
    finally:
        client.close()
    assert session.callback is None


def test_weights_client_subscriber_path() -> None:
    session = FakeSession()
    client = WeightsClient(session, Keys("t"), decode=fake_decode, poll_period_s=60.0)
    try:
        sample = type("S", (), {"payload": type("P", (), {"to_bytes": lambda _s: b"v1:10"})()})()
        session.callback(sample)
        assert client.wait_first(0.01)
        assert client.take()[0].version == 1 and client.newest_source == "broadcast"
    finally:
        client.close()


def test_pace_sleeps_until_due_and_forgives_long_stalls() -> None:
    import threading
    import time

    from fusionrl.actors.actor import _pace

    stop = threading.Event()
    now = time.monotonic()
    t0 = time.monotonic()
    assert _pace(now + 0.05, stop) == now + 0.05
    assert time.monotonic() - t0 >= 0.045
    # 10 s behind (a back-pressure stall): catch up at most 1 s, not in a 10 s burst.
    base = _pace(time.monotonic() - 10.0, stop)
    assert time.monotonic() - base <= 1.01
    stop.set()  # a stop cuts the wait short
    t0 = time.monotonic()
    _pace(time.monotonic() + 5.0, stop)
    assert time.monotonic() - t0 < 1.0


def test_wait_for_replay_looks_for_a_replay_token() -> None:
    import threading

    from fusionrl.actors.actor import _wait_for_replay

    class Live:
        def __init__(self, keys: list[str]) -> None:
            self.keys = keys

        def get(self, key: str, timeout: float) -> list[Any]:
            return [type("R", (), {"ok": type("S", (), {"key_expr": k})()})() for k in self.keys]

    class Sess:
        def __init__(self, keys: list[str]) -> None:
            self._live = Live(keys)

        def liveliness(self) -> Live:
            return self._live

    keys = Keys("t")
    stop = threading.Event()
    with_replay = Sess([keys.alive("actor", "actor-1"), "odd/key", keys.alive("replay", "replay")])
    assert _wait_for_replay(with_replay, keys, 5.0, stop)
    assert not _wait_for_replay(Sess([keys.alive("learner", "learner")]), keys, 0.2, stop)


def test_actor_config_names_bad_fields() -> None:
    from fusionrl.core.config import ConfigError, load_settings

    with pytest.raises(ConfigError, match="actor.architecture"):
        load_settings(overrides={"actor": {"architecture": "nope"}})
    with pytest.raises(ConfigError, match="epsilon_end"):
        load_settings(overrides={"actor": {"epsilon_end": 0.5, "epsilon_start": 0.2}})
    with pytest.raises(ConfigError, match="actor.policy"):
        load_settings(overrides={"actor": {"policy": "softmax"}})
