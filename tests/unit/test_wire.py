"""The wire codec: round trip, and every malformed input is a WireError with a reason."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusionrl.core import wire
from fusionrl.core.wire import KIND_EXPERIENCE, KIND_SAMPLE, Transitions, WireError, decode, encode


def random_batch(n: int, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    b = Transitions.empty(n)
    b.scans_mm[:] = rng.integers(0, wire.MAX_RANGE_MM + 1, b.scans_mm.shape)
    b.next_scans_mm[:] = rng.integers(0, wire.MAX_RANGE_MM + 1, b.scans_mm.shape)
    b.present[:] = rng.random(b.present.shape) < 0.7
    b.next_present[:] = rng.random(b.present.shape) < 0.7
    b.action[:] = rng.integers(0, wire.NUM_ACTIONS, n)
    b.reward[:] = -rng.random(n)
    b.terminated[:] = rng.random(n) < 0.1
    b.truncated[:] = rng.random(n) < 0.1
    b.weights_version[:] = rng.integers(0, 2**32, n)
    b.episode_id[:] = rng.integers(0, 2**63, n)
    b.episode_step[:] = rng.integers(0, 100, n)
    return b


@pytest.mark.parametrize("kind", [KIND_EXPERIENCE, KIND_SAMPLE])
def test_round_trip_keeps_every_field(kind: int) -> None:
    batch = random_batch(37)
    header, out = decode(encode(batch, kind=kind, sender="actor-3", seq=12), expect_kind=kind)
    assert (header.kind, header.sender, header.seq, header.count) == (kind, "actor-3", 12, 37)
    for name in wire.field_names():
        np.testing.assert_array_equal(getattr(out, name), getattr(batch, name), err_msg=name)
    assert out.present.dtype == np.bool_ and out.terminated.dtype == np.bool_


def test_size_matches_message_bytes() -> None:
    data = encode(random_batch(5), kind=KIND_EXPERIENCE, sender="a", seq=0)
    assert len(data) == wire.message_bytes(5, sender="a")


def test_metres_round_trip_is_lossless_at_one_millimetre() -> None:
    m = np.array([0.0, 0.02, 1.2345, 5.6, 7.0], dtype=np.float32)
    mm = wire.scans_to_mm(m)
    assert mm.tolist() == [0, 20, 1234, 5600, 5600] or mm.tolist() == [0, 20, 1235, 5600, 5600]
    assert np.abs(wire.mm_to_scans(mm)[:4] - m[:4]).max() <= 0.0005 + 1e-6


def _corrupt(field: str, value: object) -> bytes:
    b = random_batch(4)
    getattr(b, field)[1] = value
    return encode(b, kind=KIND_EXPERIENCE, sender="a", seq=1)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "truncated"),
        (b"XXXX" + b"\0" * 40, "bad_magic"),
        (_corrupt("action", 7), "bad_action"),
        (_corrupt("reward", np.nan), "bad_reward"),
        (_corrupt("reward", np.inf), "bad_reward"),
        (_corrupt("scans_mm", 6000), "bad_range"),
        (_corrupt("bootstrap_steps", 0), "bad_bootstrap_steps"),
        (_corrupt("bootstrap_steps", 101), "bad_bootstrap_steps"),
        (encode(random_batch(3), kind=KIND_EXPERIENCE, sender="a", seq=0)[:-1], "bad_size"),
        (encode(random_batch(3), kind=KIND_SAMPLE, sender="a", seq=0), "bad_kind"),
    ],
)
def test_malformed_messages_name_their_reason(data: bytes, reason: str) -> None:
    with pytest.raises(WireError) as info:
        decode(data, expect_kind=KIND_EXPERIENCE)
    assert info.value.reason == reason


def test_flag_bytes_other_than_0_1_are_rejected() -> None:
    n = 2
    data = bytearray(encode(random_batch(n), kind=KIND_EXPERIENCE, sender="a", seq=0))
    # terminated follows scans (768 B each), present (3), action (1), reward (4),
    # next scans (768) and next present (3), per transition.
    start = wire.HEADER_BYTES + len("a") + n * (768 + 3 + 1 + 4 + 768 + 3)
    data[start] = 2
    with pytest.raises(WireError) as info:
        decode(bytes(data))
    assert info.value.reason == "bad_flag"


def test_wrong_schema_version_and_shape() -> None:
    data = bytearray(encode(random_batch(2), kind=KIND_EXPERIENCE, sender="a", seq=0))
    struct.pack_into("<H", data, 4, 99)
    with pytest.raises(WireError, match="bad_version"):
        decode(bytes(data))
    data = encode(random_batch(2), kind=KIND_EXPERIENCE, sender="a", seq=0)
    with pytest.raises(WireError, match="bad_shape"):
        decode(data, beams=64)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=4096))
def test_fuzz_random_bytes_never_crash(data: bytes) -> None:
    try:
        decode(data)
    except WireError as exc:
        assert exc.reason


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2000), st.integers(0, 255))
def test_fuzz_single_byte_flips_either_decode_or_raise_wire_error(pos: int, value: int) -> None:
    data = bytearray(encode(random_batch(1, seed=pos), kind=KIND_EXPERIENCE, sender="act", seq=9))
    data[pos % len(data)] = value
    try:
        _, out = decode(bytes(data))
    except WireError as exc:
        assert exc.reason
    else:
        assert int(out.action.max()) < wire.NUM_ACTIONS
        assert np.isfinite(out.reward).all()


# ---- prioritized replay: sample info on replies, priorities back ---------------------------
def _with_sample_info(n: int) -> Transitions:
    b = random_batch(n, seed=5)
    b.sample_index = np.arange(n, dtype=np.uint64) + 2**40
    b.sample_weight = np.linspace(0.1, 1.0, n, dtype=np.float32)
    return b


def test_a_prioritized_sample_reply_round_trips_its_index_and_weight() -> None:
    batch = _with_sample_info(9)
    data = encode(batch, kind=KIND_SAMPLE, sender="replay", seq=4)
    assert data[7] == wire.FLAG_SAMPLE_INFO  # the flags byte: magic 4, version 2, kind 1
    assert len(data) == wire.message_bytes(9, sender="replay", sample_info=True)
    assert len(data) == wire.message_bytes(9, sender="replay") + 9 * 12
    _, out = decode(data, expect_kind=KIND_SAMPLE)
    assert out.sample_index is not None and out.sample_weight is not None
    np.testing.assert_array_equal(out.sample_index, batch.sample_index)
    np.testing.assert_array_equal(out.sample_weight, batch.sample_weight)
    part = out.select(slice(3, 6))  # the client cuts replies into minibatches
    assert part.sample_index is not None and part.sample_index.tolist() == [
        2**40 + k for k in (3, 4, 5)
    ]
    both = Transitions.concat([part, part])
    assert both.sample_weight is not None and len(both.sample_weight) == 6
    # a uniform reply is what it always was: flags 0, no extra bytes, no sample info
    plain = encode(random_batch(9, seed=5), kind=KIND_SAMPLE, sender="replay", seq=4)
    assert len(plain) == wire.message_bytes(9, sender="replay")
    assert decode(plain)[1].sample_index is None


def test_sample_info_is_refused_where_it_does_not_belong() -> None:
    with pytest.raises(ValueError, match="sample replies only"):
        encode(_with_sample_info(2), kind=KIND_EXPERIENCE, sender="a", seq=0)
    half = random_batch(2)
    half.sample_weight = np.ones(2, np.float32)
    with pytest.raises(ValueError, match="go together"):
        encode(half, kind=KIND_SAMPLE, sender="a", seq=0)
    # the flag on an experience message, and a weight outside (0, 1]
    data = bytearray(encode(random_batch(2), kind=KIND_EXPERIENCE, sender="a", seq=0))
    data[7] = wire.FLAG_SAMPLE_INFO
    with pytest.raises(WireError) as info:
        decode(bytes(data) + b"\0" * 24)
    assert info.value.reason == "bad_flags"
    bad = _with_sample_info(2)
    bad.sample_weight[1] = 1.5  # type: ignore[index]
    with pytest.raises(WireError) as info:
        decode(encode(bad, kind=KIND_SAMPLE, sender="r", seq=0))
    assert info.value.reason == "bad_weight"


def test_priorities_round_trip() -> None:
    p = wire.Priorities(
        np.array([7, 2**40, 3], dtype=np.uint64), np.array([0.5, 0.0, 12.0], np.float32), 42, 1000
    )
    data = wire.encode_priorities(p, sender="learner", seq=9)
    header, out = wire.decode_priorities(data)
    assert (header.kind, header.sender, header.seq, header.count) == (3, "learner", 9, 3)
    assert (out.learner_step, out.total_updates) == (42, 1000)
    np.testing.assert_array_equal(out.index, p.index)
    np.testing.assert_array_equal(out.td_abs, p.td_abs)
    assert len(data) == wire.HEADER_BYTES + len("learner") + 16 + 3 * 12


def _priorities(td: float = 1.0, total: int = 10) -> bytes:
    p = wire.Priorities(np.arange(4, dtype=np.uint64), np.full(4, td, np.float32), 1, total)
    return wire.encode_priorities(p, sender="learner", seq=0)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"FUSN", "truncated"),
        (_priorities()[:-1], "bad_size"),
        (_priorities() + b"\0", "bad_size"),
        (_priorities(td=np.nan), "bad_priority"),
        (_priorities(td=-1.0), "bad_priority"),
        (_priorities(td=np.inf), "bad_priority"),
        (_priorities(total=0), "bad_progress"),
        (encode(random_batch(2), kind=KIND_SAMPLE, sender="r", seq=0), "bad_kind"),
    ],
)
def test_malformed_priorities_name_their_reason(data: bytes, reason: str) -> None:
    with pytest.raises(WireError) as info:
        wire.decode_priorities(data)
    assert info.value.reason == reason
    # and the other way round: a priorities message is no Transitions batch
    with pytest.raises(WireError, match="bad_kind"):
        decode(_priorities())


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 120), st.integers(0, 255))
def test_fuzz_priorities_byte_flips_decode_or_raise_wire_error(pos: int, value: int) -> None:
    data = bytearray(_priorities())
    data[pos % len(data)] = value
    try:
        _, out = wire.decode_priorities(bytes(data))
    except WireError as exc:
        assert exc.reason
    else:
        assert np.isfinite(out.td_abs).all() and out.td_abs.min() >= 0 and out.total_updates >= 1


def test_the_epoch_round_trips_and_a_version_2_message_is_told_why() -> None:
    data = encode(random_batch(2), kind=KIND_EXPERIENCE, sender="a", seq=3, epoch=2**64 - 5)
    header, _ = decode(data)
    assert (header.seq, header.epoch) == (3, 2**64 - 5)
    old = bytearray(data[:26])  # a version-2 header: 26 bytes, no epoch
    struct.pack_into("<H", old, 4, 2)
    with pytest.raises(WireError, match=r"schema version 2 \(before the sender epoch.*speaks 3"):
        decode(bytes(old) + data[34:])


def _acks(status: int = wire.ACK_LOGGED) -> bytes:
    acks = wire.Acks(np.array([0, 5, 2**63], np.uint64), np.array([status, 3, 4], np.uint8))
    return wire.encode_ack(acks, sender="replay", seq=4, epoch=2**64 - 1)


def test_acks_round_trip() -> None:
    header, acks = wire.decode_ack(_acks())
    assert (header.kind, header.sender, header.seq, header.epoch) == (4, "replay", 4, 2**64 - 1)
    assert acks.seq.tolist() == [0, 5, 2**63]
    assert acks.status.tolist() == [wire.ACK_LOGGED, wire.ACK_HELD, wire.ACK_REFUSED]
    assert len(_acks()) == wire.HEADER_BYTES + len("replay") + 3 * 9


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"FUSN\x03\x00", "truncated"),
        (_acks()[:-1], "bad_size"),
        (_acks() + b"\0", "bad_size"),
        (_acks(status=0), "bad_status"),
        (_acks(status=9), "bad_status"),
        (_priorities(), "bad_kind"),
        (encode(random_batch(2), kind=KIND_EXPERIENCE, sender="a", seq=0), "bad_kind"),
    ],
)
def test_malformed_acks_name_their_reason(data: bytes, reason: str) -> None:
    with pytest.raises(WireError) as info:
        wire.decode_ack(data)
    assert info.value.reason == reason
    with pytest.raises(WireError, match="bad_kind"):
        decode(_acks())  # an ack is no Transitions batch


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 80), st.integers(0, 255))
def test_fuzz_ack_byte_flips_decode_or_raise_wire_error(pos: int, value: int) -> None:
    data = bytearray(_acks())
    data[pos % len(data)] = value
    try:
        _, acks = wire.decode_ack(bytes(data))
    except WireError as exc:
        assert exc.reason
    else:
        assert np.isin(acks.status, wire.ACK_STATUSES).all() and len(acks.seq) == len(acks.status)


# ---- the previous actions (FLAG_PREV_ACTION) -----------------------------------------------
def _with_prev(n: int, seed: int = 0) -> Transitions:
    b = random_batch(n, seed=seed)
    rng = np.random.default_rng(seed + 1)
    b.prev_action = rng.integers(0, wire.PREV_NONE + 1, (n, 2)).astype(np.uint8)
    b.prev_action[0] = (wire.PREV_NONE, b.action[0])  # an episode's first state
    return b


@pytest.mark.parametrize("kind", [KIND_EXPERIENCE, KIND_SAMPLE])
def test_the_previous_actions_round_trip_alone(kind: int) -> None:
    batch = _with_prev(6)
    data = encode(batch, kind=kind, sender="a", seq=1)
    assert data[7] == wire.FLAG_PREV_ACTION == 0x08
    assert len(data) == wire.message_bytes(6, sender="a", prev_action=True)
    assert len(data) == wire.message_bytes(6, sender="a") + 6 * 2
    _, out = decode(data, expect_kind=kind)
    assert out.prev_action is not None and out.prev_action.dtype == np.uint8
    np.testing.assert_array_equal(out.prev_action, batch.prev_action)
    assert (out.demo, out.can_robot, out.sample_index) == (None, None, None)
    for name in wire.field_names():
        np.testing.assert_array_equal(getattr(out, name), getattr(batch, name), err_msg=name)
    # a message without them is what it always was: flags 0, no extra bytes, none decoded
    plain = encode(random_batch(6), kind=kind, sender="a", seq=2)
    assert plain[7] == 0 and len(plain) == wire.message_bytes(6, sender="a")
    assert decode(plain)[1].prev_action is None


def test_the_previous_actions_come_last_beside_every_other_column() -> None:
    batch = _with_prev(5, seed=3)
    batch.sample_index = np.arange(5, dtype=np.uint64) + 2**33
    batch.sample_weight = np.linspace(0.2, 1.0, 5, dtype=np.float32)
    batch.demo = np.array([True, False, True, False, False])
    batch.can_robot = np.array([[0.5, -0.5], [np.nan, np.nan], [1, 2], [3, 4], [0, 0]], np.float32)
    data = encode(batch, kind=KIND_SAMPLE, sender="replay", seq=7)
    flags = wire.FLAG_SAMPLE_INFO | wire.FLAG_DEMO | wire.FLAG_PRIVILEGED | wire.FLAG_PREV_ACTION
    assert data[7] == flags == 0x0F
    kw = {"sample_info": True, "demo": True, "privileged": True}
    assert len(data) == wire.message_bytes(5, sender="replay", prev_action=True, **kw)
    assert len(data) == wire.message_bytes(5, sender="replay", **kw) + 5 * 2
    assert batch.prev_action is not None
    assert data[-10:] == batch.prev_action.tobytes()  # after can_robot, last
    _, out = decode(data, expect_kind=KIND_SAMPLE)
    np.testing.assert_array_equal(out.prev_action, batch.prev_action)
    np.testing.assert_array_equal(out.can_robot, batch.can_robot)  # NaN row included
    np.testing.assert_array_equal(out.demo, batch.demo)
    np.testing.assert_array_equal(out.sample_index, batch.sample_index)
    np.testing.assert_array_equal(out.sample_weight, batch.sample_weight)
    # and on experience (no sample info): demo, can_robot, then prev_action
    batch.sample_index = batch.sample_weight = None
    _, out = decode(encode(batch, kind=KIND_EXPERIENCE, sender="a", seq=8))
    np.testing.assert_array_equal(out.prev_action, batch.prev_action)
    np.testing.assert_array_equal(out.can_robot, batch.can_robot)
    np.testing.assert_array_equal(out.demo, batch.demo)


@pytest.mark.parametrize("column", [0, 1])
def test_a_previous_action_beyond_prev_none_is_refused(column: int) -> None:
    batch = _with_prev(3)
    assert batch.prev_action is not None
    batch.prev_action[2, column] = wire.PREV_NONE + 1  # 8
    with pytest.raises(WireError) as info:
        decode(encode(batch, kind=KIND_EXPERIENCE, sender="a", seq=0))
    assert info.value.reason == "bad_prev_action"
    batch.prev_action[2, column] = 255
    with pytest.raises(WireError) as info:
        decode(encode(batch, kind=KIND_SAMPLE, sender="a", seq=0))
    assert info.value.reason == "bad_prev_action"
    batch.prev_action[2, column] = wire.PREV_NONE  # "none" itself is a value
    _, out = decode(encode(batch, kind=KIND_EXPERIENCE, sender="a", seq=0))
    assert out.prev_action is not None and out.prev_action[2, column] == wire.PREV_NONE


@pytest.mark.parametrize("bit", [0x10, 0x20, 0x40, 0x80])
def test_a_flags_byte_with_an_unknown_bit_is_bad_flags(bit: int) -> None:
    data = bytearray(encode(_with_prev(2), kind=KIND_EXPERIENCE, sender="a", seq=0))
    data[7] |= bit
    with pytest.raises(WireError) as info:
        decode(bytes(data))
    assert info.value.reason == "bad_flags"


def test_the_flag_without_its_bytes_is_bad_size() -> None:
    data = bytearray(encode(random_batch(3), kind=KIND_EXPERIENCE, sender="a", seq=0))
    data[7] = wire.FLAG_PREV_ACTION
    with pytest.raises(WireError) as info:
        decode(bytes(data))
    assert info.value.reason == "bad_size"
    _, out = decode(bytes(data) + bytes([1, 2] * 3))
    assert out.prev_action is not None and out.prev_action.tolist() == [[1, 2]] * 3


def test_concat_fills_parts_without_previous_actions_with_prev_none() -> None:
    a, b = _with_prev(2, seed=1), random_batch(3, seed=2)
    assert b.prev_action is None and a.prev_action is not None
    np.testing.assert_array_equal(b.prev_action_or_none(), np.full((3, 2), 7, np.uint8))
    both = Transitions.concat([b, a])
    assert both.prev_action is not None and both.prev_action.dtype == np.uint8
    assert both.prev_action.shape == (5, 2)
    assert (both.prev_action[:3] == wire.PREV_NONE).all()
    np.testing.assert_array_equal(both.prev_action[3:], a.prev_action)
    np.testing.assert_array_equal(
        both.select(np.array([4, 0])).prev_action, [a.prev_action[1], [7, 7]]
    )
    middle = both.select(slice(1, 3)).prev_action
    assert middle is not None and middle.tolist() == [[7, 7], [7, 7]]
    # parts of which none carries them: none
    assert Transitions.concat([b, random_batch(1)]).prev_action is None
    assert b.select(slice(0, 2)).prev_action is None


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2000), st.integers(0, 255))
def test_fuzz_byte_flips_of_a_message_with_every_column(pos: int, value: int) -> None:
    b = _with_prev(1, seed=pos)
    b.demo = np.array([True])
    b.can_robot = np.array([[0.5, -1.0]], np.float32)
    data = bytearray(encode(b, kind=KIND_EXPERIENCE, sender="act", seq=9))
    data[pos % len(data)] = value
    try:
        _, out = decode(bytes(data))
    except WireError as exc:
        assert exc.reason
    else:
        assert int(out.action.max()) < wire.NUM_ACTIONS
        if out.prev_action is not None:
            assert out.prev_action.shape == (1, 2) and int(out.prev_action.max()) <= wire.PREV_NONE
