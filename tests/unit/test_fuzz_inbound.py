"""Every kind of message a process takes from the network, fuzzed against its real decoder:
experience through the replay's own ingest step, sample-query parameters, priorities
through the prioritized table, acks through the actor's inserter callback, weights through the
actors' decoder, and control/actors parameters and replies. The property is always the same: the
input is either accepted (and then valid) or refused with its own error, counted where the
service counts, and nothing else is ever raised.
"""

from __future__ import annotations

import json
import queue
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fusionrl.app.control import ActorControl, ControlError, _control_get
from fusionrl.core import wire
from fusionrl.core.config import ReplayConfig
from fusionrl.core.keys import Keys
from fusionrl.core.wire import KIND_EXPERIENCE, Priorities, Transitions, encode, encode_priorities
from fusionrl.models import weights as model_weights
from fusionrl.models.weights import WeightsError
from fusionrl.replay.plausible import Plausibility
from fusionrl.replay.service import ServiceState, _apply_priorities, _ingest, _parse
from fusionrl.replay.table import Table

KEYS = Keys("fuzz")
CHECK = Plausibility(reward_min_per_step=-1.0, reward_max_per_step=0.0, max_episode_steps=100)
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid(n: int = 4, seq: int = 0) -> bytes:
    t = Transitions.empty(n)
    t.reward[:] = -0.5
    t.episode_step[:] = np.arange(n)
    return encode(t, kind=KIND_EXPERIENCE, sender="a", seq=seq, epoch=9)


def _counted(table: Table) -> int:
    return table.counters.inserted_messages + sum(table.counters.rejects.values())


# ---- experience: the replay's ingest step, whole ---------------------------------------------
@st.composite
def experience(draw: st.DrawFn) -> tuple[str, bytes]:
    """A message that decodes as far as the header says, with any field values at all."""
    n = draw(st.integers(1, 6))
    t = Transitions.empty(n)
    for name, hi in (("action", 12), ("episode_step", 2**16 - 1), ("bootstrap_steps", 255)):
        getattr(t, name)[:] = draw(st.lists(st.integers(0, hi), min_size=n, max_size=n))
    t.reward[:] = draw(
        st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=n, max_size=n)
    )
    t.terminated[:] = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    t.truncated[:] = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    t.scans_mm[:, 0, 0] = draw(st.integers(0, 2**16 - 1))
    sender = draw(st.sampled_from(["a", "b", "a-b.c"]))
    data = bytearray(
        encode(
            t,
            kind=draw(st.sampled_from([1, 2])),
            sender=sender,
            seq=draw(st.integers(0, 2**64 - 1)),
            epoch=draw(st.integers(0, 2**64 - 1)),
        )
    )
    for _ in range(draw(st.integers(0, 3))):  # and a few bytes anywhere changed
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    if draw(st.booleans()):
        data = data[: draw(st.integers(0, len(data)))]
    key_sender = draw(st.sampled_from([sender, "someone-else"]))
    return f"fusion/fuzz/experience/{key_sender}", bytes(data)


@FAST
@given(st.lists(experience(), min_size=1, max_size=8))
def test_fuzz_experience_is_stored_valid_or_counted_as_one_reject(
    messages: list[tuple[str, bytes]],
) -> None:
    table = Table(ReplayConfig(capacity=200, min_size_to_sample=10, seq_window=16))
    state = ServiceState(table, CHECK)
    acks = state.acks
    for i, (key, payload) in enumerate(messages):
        before, stored = _counted(table), table.counters.inserted_messages
        _ingest(state, key, payload)
        assert _counted(table) == before + 1, f"message {i} neither stored nor counted"
        if table.counters.inserted_messages > stored:  # stored: so it was valid
            header, batch = wire.decode(payload, expect_kind=KIND_EXPERIENCE)
            CHECK.check(batch)
            assert key.endswith("/" + header.sender)
    acked = sum(acks.acked.values())
    assert acked == table.counters.inserted_messages + sum(
        table.counters.rejects.get(r, 0) for r in ("duplicate", "stale_seq", "suspect_seq")
    )
    s = table.storage
    if s.size:  # what is stored reads back within the wire's limits
        got = s.gather(np.arange(s.size))
        assert got.action.max() < wire.NUM_ACTIONS and np.isfinite(got.reward).all()
        k = got.bootstrap_steps.astype(np.float32)
        assert (got.reward >= -k).all() and (got.reward <= 0).all()


# ---- replay/sample parameters ------------------------------------------------------------------
class _Query:
    def __init__(self, text: str) -> None:
        self.parameters = zenoh.Parameters(text)


_PARAM = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_=;&0123456789-+. x", max_size=60)


@FAST
@given(
    st.one_of(
        _PARAM,
        st.builds(
            "batch_size={};num_batches={}".format,
            st.one_of(st.integers(-10, 10**6), _PARAM),
            st.one_of(st.integers(-10, 10**6), _PARAM),
        ),
        st.builds(
            "batch_size={};num_batches={};timeout_ms={}".format,
            st.integers(1, 64),
            st.integers(1, 4),
            st.one_of(st.integers(-10, 10**6), _PARAM),
        ),
    )
)
def test_fuzz_sample_parameters_are_in_bounds_or_a_value_error(text: str) -> None:
    cfg = ReplayConfig(capacity=1000, min_size_to_sample=10)
    try:
        batch_size, num_batches, timeout_s = _parse(_Query(text), cfg)  # type: ignore[arg-type]
    except ValueError as exc:
        assert any(name in str(exc) for name in ("batch_size", "num_batches", "timeout_ms"))
        return
    assert 1 <= batch_size <= cfg.max_batch_size
    assert 1 <= num_batches <= cfg.max_batches_per_query
    assert timeout_s is None or timeout_s > 0


# ---- priorities: into a prioritized table ------------------------------------------------------
@FAST
@given(
    st.lists(st.tuples(st.integers(0, 2**64 - 1), st.floats(width=32)), min_size=1, max_size=8),
    st.integers(0, 3),
    st.binary(max_size=8),
    st.integers(0, 200),
)
def test_fuzz_priorities_apply_or_count_a_reject(
    entries: list[tuple[int, float]], total: int, junk: bytes, cut: int
) -> None:
    table = Table(
        ReplayConfig(capacity=64, min_size_to_sample=10, sampling="prioritized", seq_window=16)
    )
    _ingest(ServiceState(table, CHECK), "fusion/fuzz/experience/a", _valid(8))
    index = np.array([e[0] for e in entries], np.uint64)
    td = np.array([e[1] for e in entries], np.float32)
    good = encode_priorities(Priorities(index, td, 1, total), sender="learner", seq=0)
    updates: queue.Queue[bytes] = queue.Queue()
    for payload in (good, good[:cut] + junk, junk):
        updates.put(payload)
    _apply_priorities(updates, table)
    c = table.counters
    rejects = sum(v for k, v in c.rejects.items() if k.startswith("priorities_"))
    assert c.priority_messages + rejects == 3
    assert c.priority_updates_applied + c.priority_updates_stale <= 3 * len(entries)
    assert table.priorities is not None
    stats = table.priorities.stats(table.storage.size)
    assert all(np.isfinite(v) for v in stats.values() if isinstance(v, float))


# ---- acks: the actor's decoder ---------------------------------------------------------------
@FAST
@given(st.binary(max_size=120), st.integers(0, 80), st.integers(0, 255))
def test_fuzz_acks_decode_or_raise_wire_error(junk: bytes, pos: int, value: int) -> None:
    acks = wire.Acks(np.arange(3, dtype=np.uint64), np.array([1, 3, 4], np.uint8))
    flipped = bytearray(wire.encode_ack(acks, sender="replay", seq=0, epoch=5))
    flipped[pos % len(flipped)] = value
    for data in (junk, bytes(flipped)):
        try:
            _, got = wire.decode_ack(data)
        except wire.WireError as exc:
            assert exc.reason
        else:
            assert np.isin(got.status, wire.ACK_STATUSES).all()


# ---- weights: what every actor decodes -----------------------------------------------------
@pytest.fixture(scope="module")
def weights_bytes() -> bytes:
    from fusionrl.models import make_q_network

    net = make_q_network("single", seed=0)
    return model_weights.to_bytes(net, architecture="single", version=3, learner_step=7)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.data())
def test_fuzz_weights_load_valid_or_raise_weights_error(weights_bytes: bytes, data: Any) -> None:
    (n,) = np.frombuffer(weights_bytes[:8], "<u8")
    blob = bytearray(weights_bytes)
    # mostly in the JSON header (where the structure is), sometimes in the tensors
    where = data.draw(st.sampled_from(["header", "anywhere", "cut", "junk"]))
    if where == "junk":
        blob = bytearray(data.draw(st.binary(max_size=300)))
    elif where == "cut":
        blob = blob[: data.draw(st.integers(0, len(blob) - 1))]
    else:
        hi = 8 + int(n) if where == "header" else len(blob)
        for _ in range(data.draw(st.integers(1, 4))):
            blob[data.draw(st.integers(0, hi - 1))] = data.draw(st.integers(0, 255))
    try:
        loaded = model_weights.from_bytes(bytes(blob), expect_architecture="single")
    except WeightsError:
        return
    assert loaded.architecture == "single" and loaded.version >= 0
    assert all(bool(np.isfinite(t.numpy()).all()) for t in loaded.state_dict.values())


# ---- control/actors: the supervisor's parameters, and the replies `fusion scale` reads ---------
@FAST
@given(st.one_of(st.none(), st.text(max_size=30), st.integers(-5, 10**9).map(str)))
def test_fuzz_control_parameter_sets_a_bounded_target_or_is_refused(raw: str | None) -> None:
    control = ActorControl(2, max_actors=16)
    try:
        body = control.request(raw)
    except ValueError as exc:
        assert str(exc).startswith("n=")
        assert control.target == 2
        return
    assert 0 <= body["target"] <= 16 and body["target"] == control.target


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Reply:
    def __init__(self, data: bytes, ok: bool) -> None:
        self.ok = type("Ok", (), {"payload": _Payload(data)})() if ok else None
        self.err = None if ok else type("Err", (), {"payload": _Payload(data)})()


class _Session:
    def __init__(self, replies: list[_Reply]) -> None:
        self.replies = replies

    def get(self, selector: str, timeout: float) -> list[_Reply]:
        return self.replies


_JSONISH = st.one_of(
    st.binary(max_size=40),
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.text(max_size=8),
        lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids),
        max_leaves=6,
    ).map(lambda v: json.dumps(v).encode()),
)


@FAST
@given(st.lists(st.tuples(_JSONISH, st.booleans()), max_size=3))
def test_fuzz_control_replies_give_a_record_or_a_control_error(
    replies: list[tuple[bytes, bool]],
) -> None:
    session = _Session([_Reply(data, ok) for data, ok in replies])
    try:
        body = _control_get(session, KEYS, 3, 0.1)
    except ControlError as exc:
        assert "control/actors" in str(exc)
        return
    assert all(isinstance(body[k], int) for k in ("target", "running", "alive"))
