"""What the replay acknowledges (fusionrl/replay/acks.py): logged only once the log holds the
message, in memory only without a log or when the append fails, a repeat as held, a message the
window refuses for good as refused, and nothing at all for a message that fails validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusionrl.core.config import ReplayConfig
from fusionrl.core.keys import Keys
from fusionrl.core.wire import (
    ACK_HELD,
    ACK_LOGGED,
    ACK_REFUSED,
    ACK_STORED,
    KIND_EXPERIENCE,
    Transitions,
    decode_ack,
    encode,
    encode_ack,
)
from fusionrl.replay.acks import AckBook
from fusionrl.replay.log import IngestLog, read_segment
from fusionrl.replay.plausible import Plausibility
from fusionrl.replay.service import ServiceState, _ingest
from fusionrl.replay.table import Table

KEYS = Keys("t")
CHECK = Plausibility(reward_min_per_step=-1.0, reward_max_per_step=0.0, max_episode_steps=100)


def message(seq: int, *, epoch: int = 7, sender: str = "a", n: int = 4) -> bytes:
    t = Transitions.empty(n)
    t.episode_id[:] = seq
    return encode(t, kind=KIND_EXPERIENCE, sender=sender, seq=seq, epoch=epoch)


def acked(book: AckBook) -> dict[tuple[str, int], list[tuple[int, int]]]:
    out = {}
    for sender, epoch, acks in book.take():
        # what goes on the wire decodes to the same
        header, back = decode_ack(encode_ack(acks, sender="replay", seq=0, epoch=epoch))
        assert header.epoch == epoch
        out[(sender, epoch)] = list(zip(back.seq.tolist(), back.status.tolist(), strict=True))
    return out


def test_with_a_log_an_ack_says_logged_and_the_record_is_on_disk_first(tmp_path: Path) -> None:
    table = Table(ReplayConfig(capacity=1000, min_size_to_sample=10, seq_window=4))
    log = IngestLog(tmp_path, fsync_period_s=1.0)
    log.start_segment(0)
    state = ServiceState(table, CHECK, log=log)
    book = state.acks
    for seq in (0, 1, 1, 3, 2, 6, 0):  # a repeat, a gap, a late one, a gap, then a stale 0
        _ingest(state, "x/a", message(seq))
    _ingest(state, "x/b", message(0, sender="b", epoch=8))
    _ingest(state, "x/a", b"garbage" * 10)  # no ack: untrusted
    _ingest(state, "x/other", message(4))  # sender_mismatch
    got = acked(book)
    assert got == {
        ("a", 7): [(0, 1), (1, 1), (1, 3), (3, 1), (2, 1), (6, 1), (0, 4)],
        ("b", 8): [(0, ACK_LOGGED)],
    }
    assert (ACK_LOGGED, ACK_HELD, ACK_REFUSED) == (1, 3, 4)
    # every message acknowledged as logged is in the log's file already (no close, no fsync)
    records, _, torn = read_segment(next(tmp_path.glob("log-*.bin")))
    assert not torn and len(records) == 6 == book.acked["logged"]
    assert book.acked == {"logged": 6, "stored": 0, "held": 1, "refused": 1}
    assert book.acked_transitions == table.storage.size == 6 * 4
    assert table.counters.rejects == {
        "duplicate": 1,
        "stale_seq": 1,
        "bad_magic": 1,
        "sender_mismatch": 1,
    }
    assert list(book.take()) == []  # taken once


def test_without_a_log_or_when_its_append_fails_an_ack_says_in_memory_only(tmp_path: Path) -> None:
    table = Table(ReplayConfig(capacity=1000, min_size_to_sample=10))
    memory_only = ServiceState(table, CHECK)
    book = memory_only.acks
    _ingest(memory_only, "x/a", message(0))

    class FullDisk(IngestLog):
        def append(self, payload: bytes) -> None:
            raise OSError(28, "No space left on device")

    full = FullDisk(tmp_path, fsync_period_s=1.0)
    full.start_segment(0)
    failing = ServiceState(table, CHECK, log=full, acks=book)
    _ingest(failing, "x/a", message(1))
    assert acked(book) == {("a", 7): [(0, ACK_STORED), (1, ACK_STORED)]}
    assert failing.log_write_errors == 1 and table.storage.size == 8
    assert book.stats()["replay/acked_messages"] == {
        "logged": 0,
        "stored": 2,
        "held": 0,
        "refused": 0,
    }


def test_a_suspect_jump_is_refused_so_the_sender_stops_resending_it() -> None:
    table = Table(ReplayConfig(capacity=1000, min_size_to_sample=10, seq_window=8))
    state = ServiceState(table, CHECK)
    book = state.acks
    for seq in (0, 2**40):
        _ingest(state, "x/a", message(seq))
    assert acked(book)[("a", 7)] == [(0, ACK_STORED), (2**40, ACK_REFUSED)]
    assert np.array_equal(table.storage.gather(np.arange(4)).episode_id, np.zeros(4))
