"""The replay's append-only log (fusionrl/replay/log.py): records round-trip, a torn tail is dropped
and counted, and a table rebuilt from its last snapshot plus the log equals the table that was never
stopped: every accepted transition, the totals and the sequence baselines."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fusionrl.core.config import ReplayConfig
from fusionrl.core.keys import Keys
from fusionrl.core.spec import PREV_NONE
from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, decode, encode, field_names
from fusionrl.replay.log import IngestLog, read_segment, segments
from fusionrl.replay.plausible import Plausibility
from fusionrl.replay.service import ServiceState, _ingest, _snapshot, open_state
from fusionrl.replay.table import Table

KEYS = Keys("t")
CHECK = Plausibility(reward_min_per_step=-1.0, reward_max_per_step=0.0, max_episode_steps=100)


def message(seq: int, *, n: int = 8, epoch: int = 5, prev: bool = False) -> bytes:
    t = Transitions.empty(n)
    t.episode_id[:] = seq
    t.episode_step[:] = np.arange(n)
    t.reward[:] = -np.arange(n) / n
    t.scans_mm[:] = (seq * 13 + np.arange(n))[:, None, None] % 5600
    if prev:  # the previous actions of s and s' (FLAG_PREV_ACTION)
        t.action[:] = (seq + np.arange(n)) % 7
        t.prev_action = np.stack((np.roll(t.action, 1), t.action), 1).astype(np.uint8)
        t.prev_action[0, 0] = PREV_NONE
    return encode(t, kind=KIND_EXPERIENCE, sender="a", seq=seq, epoch=epoch)


def test_records_round_trip_and_a_torn_tail_is_dropped_counted_and_cut(tmp_path: Path) -> None:
    log = IngestLog(tmp_path, fsync_period_s=1.0)
    log.start_segment(0)
    payloads = [message(s) for s in range(3)]
    for p in payloads:
        log.append(p)
    assert log.unsynced_messages == 3
    log.sync()
    assert log.unsynced_messages == 0
    log.close()
    ((_, path),) = segments(tmp_path)
    whole = path.stat().st_size
    with open(path, "ab") as f:
        f.write(b"\x10\x00\x00\x00junk")  # a record cut by a crash
    again = IngestLog(tmp_path, fsync_period_s=1.0)
    assert list(again.recover(since_tail=0)) == payloads
    assert (again.replayed_messages, again.torn_records) == (3, 1)
    assert path.stat().st_size == whole
    assert read_segment(path) == (payloads, whole, False)


def _decoded(payload: bytes) -> tuple[Any, Transitions]:
    return decode(payload, expect_kind=KIND_EXPERIENCE)


def _cfg(tmp_path: Path) -> ReplayConfig:
    return ReplayConfig(
        capacity=1000, min_size_to_sample=10, snapshot_dir=str(tmp_path), log_fsync_period_s=0
    )


def _start(cfg: ReplayConfig) -> tuple[Table, IngestLog, ServiceState]:
    """What serve does at start (restore, replay the log, begin a segment): the table, the log
    and the service's state."""
    state = open_state(cfg, CHECK)
    assert state.log is not None
    return state.table, state.log, state


def test_snapshot_plus_log_restores_everything_accepted(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path)
    table, log, state = _start(cfg)
    for seq in (0, 1, 2, 4):  # 3 is lost on the way
        _ingest(state, "x/a", message(seq))
    _snapshot(state)  # snapshot at tail 32, a new segment begins
    for seq in (5, 3, 3, 6):  # 3 late, then a duplicate
        _ingest(state, "x/a", message(seq))
    # SIGKILL here: no close, no final snapshot; the log's records are in the kernel already.
    rebuilt, relog, _ = _start(cfg)
    assert relog.replayed_messages == 3  # the three accepted since the snapshot
    assert rebuilt.storage.size == table.storage.size == 7 * 8
    assert rebuilt.counters.inserted_transitions == table.counters.inserted_transitions == 56
    # The baselines: the window (so a repeat is still a duplicate) and the loss, exactly. Only
    # rejected messages are not logged, so the duplicate seen after the snapshot is not counted.
    before, after = table.senders["a"].to_json(), rebuilt.senders["a"].to_json()
    for k in ("epochs", "lost_batches", "late_batches", "inserted_transitions"):
        assert after[k] == before[k], k
    assert rebuilt.insert(*_decoded(message(6))) == "duplicate"
    got = rebuilt.storage.gather(np.arange(56))
    want = table.storage.gather(np.arange(56))
    for name in field_names():
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    # And the next start after that finds the same again (the log is not replayed twice).
    relog.close()
    third, _, _ = _start(cfg)
    assert third.counters.inserted_transitions == 56


def test_segments_older_than_every_kept_snapshot_are_deleted(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path).model_copy(update={"snapshots_kept": 1})
    table, log, state = _start(cfg)
    for seq in range(6):
        _ingest(state, "x/a", message(seq))
        _snapshot(state)
    assert [base for base, _ in segments(tmp_path)] == [48]
    log.close()
    again, _, _ = _start(cfg)
    assert again.counters.inserted_transitions == 48


def test_a_corrupt_first_snapshot_still_has_the_log_before_it(tmp_path: Path) -> None:
    # With snapshots_kept = 2 and only one snapshot written, the segments before it stay: if it
    # is damaged, the start falls back to nothing and the log alone (scripts/chaos.sh damages one).
    cfg = _cfg(tmp_path)
    table, log, state = _start(cfg)
    for seq in range(3):
        _ingest(state, "x/a", message(seq))
    _snapshot(state)
    _ingest(state, "x/a", message(3))
    log.close()
    (snap,) = tmp_path.glob("snapshot-*")
    victim = sorted(snap.glob("*.npy"))[0]
    victim.write_bytes(victim.read_bytes()[:20])
    again, relog, st = _start(cfg)
    assert st.restored_from is None and relog.replayed_messages == 4
    assert again.storage.size == again.counters.inserted_transitions == 32
    # the damaged one was set aside, so one good snapshot is still too few to prune by
    _snapshot(st)
    assert [base for base, _ in segments(tmp_path)] == [0, 24, 32]
    assert [p.name for p in tmp_path.glob("damaged-*")] == [f"damaged-snapshot-{24:016d}"]


def test_a_damaged_snapshot_is_set_aside_so_the_good_older_one_is_kept(tmp_path: Path) -> None:
    # S1 good, S2 damaged: the start falls back to S1 and the log. Counted among the 2 kept,
    # S2 would push S1 (and the log since S1) out at the next snapshot, and a damaged S3 then
    # would leave nothing to fall back to.
    cfg = _cfg(tmp_path)
    table, log, state = _start(cfg)
    for seq in range(6):
        _ingest(state, "x/a", message(seq))
        if seq in (1, 3):
            _snapshot(state)  # S1 at 16, S2 at 32
    log.close()

    def damage(tail: int) -> None:
        victim = sorted((tmp_path / f"snapshot-{tail:016d}").glob("*.npy"))[0]
        victim.write_bytes(victim.read_bytes()[:20])

    damage(32)
    again, relog, st = _start(cfg)
    assert st.restored_from is not None
    assert st.restored_from.endswith(f"snapshot-{16:016d}")
    assert (tmp_path / f"damaged-snapshot-{32:016d}").is_dir()
    _ingest(st, "x/a", message(6))
    _snapshot(st)  # S3 at 56; kept: S3 and S1
    relog.close()
    damage(56)
    third, _, st3 = _start(cfg)
    assert st3.restored_from is not None
    assert st3.restored_from.endswith(f"snapshot-{16:016d}")
    assert third.storage.size == third.counters.inserted_transitions == 7 * 8


@pytest.mark.parametrize("logged", [False, True])
def test_the_previous_actions_survive_a_kill_from_the_snapshot_or_the_log(
    tmp_path: Path, logged: bool
) -> None:
    # logged=False: the only messages with previous actions are in the snapshot (its meta says
    # so); True: only in the log after it (replaying them turns them on)
    cfg = _cfg(tmp_path)
    table, log, state = _start(cfg)
    _ingest(state, "x/a", message(0, prev=not logged))
    _ingest(state, "x/a", message(1))
    _snapshot(state)
    _ingest(state, "x/a", message(2, prev=logged))
    _ingest(state, "x/a", message(3))
    rebuilt, relog, _ = _start(cfg)  # SIGKILL before: no final snapshot
    assert relog.replayed_messages == 2
    got, want = rebuilt.storage.all(), table.storage.all()
    assert rebuilt.storage.has_prev_action and table.storage.has_prev_action
    assert got.prev_action is not None and want.prev_action is not None
    np.testing.assert_array_equal(got.prev_action, want.prev_action)
    first = 16 if logged else 0  # the rows of the one message that carried them
    assert got.prev_action[first, 0] == PREV_NONE and got.prev_action[first + 1, 0] != PREV_NONE
    plain = np.ones(32, bool)
    plain[first : first + 8] = False
    assert (got.prev_action[plain] == PREV_NONE).all()
