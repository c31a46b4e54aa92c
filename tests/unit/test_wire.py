"""The wire codec: round trip, and every malformed input is a WireError with a reason."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion import wire
from fusion.wire import KIND_EXPERIENCE, KIND_SAMPLE, Transitions, WireError, decode, encode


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
