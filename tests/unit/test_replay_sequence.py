"""Sequence accounting that one message cannot poison (fusionrl/replay/sequence.py): any
repeat inside the window is a duplicate, a huge jump is a suspect message and not 10^19 lost
batches, a restart is a new epoch and not seq 0, and the baselines survive a restart of the
replay through its snapshot."""

from __future__ import annotations

from pathlib import Path

from fusionrl.core.config import ReplayConfig
from fusionrl.core.wire import Header, Transitions
from fusionrl.replay.sequence import EPOCHS_KEPT, REJECTED, SenderTrack
from fusionrl.replay.snapshot import restore_latest, write_snapshot
from fusionrl.replay.table import Table

E = 0x5EED


def _table(**kw: object) -> Table:
    return Table(ReplayConfig(**{"capacity": 1000, "min_size_to_sample": 10, **kw}))


def put(table: Table, seq: int, *, sender: str = "a", epoch: int = E) -> bool:
    h = Header(kind=1, sender=sender, seq=seq, count=2, sensors=3, beams=128, epoch=epoch)
    return table.insert(h, Transitions.empty(2)) not in REJECTED


def test_a_repeat_that_is_not_the_newest_is_a_duplicate() -> None:
    table = _table()
    stored = [put(table, s) for s in (1, 5, 3, 4, 2, 2, 5, 1)]
    assert stored == [True] * 5 + [False] * 3
    assert table.storage.size == 5 * 2
    t = table.senders["a"]
    assert (t.duplicate_batches, t.late_batches, t.lost_batches) == (3, 3, 0)
    assert table.counters.rejects == {"duplicate": 3}


def test_a_huge_jump_is_one_suspect_message_not_lost_batches() -> None:
    table = _table(seq_window=64)
    put(table, 0)
    assert not put(table, 2**63)
    assert [put(table, s) for s in (1, 2)] == [True, True]  # the real stream goes on
    t = table.senders["a"]
    assert (t.lost_batches, t.suspect_messages) == (0, 1)
    assert table.counters.rejects == {"suspect_seq": 1}
    assert put(table, 2 + 64)  # a jump within the window is loss
    assert t.lost_batches == 63


def test_a_real_jump_resynchronises_when_the_stream_continues_from_it() -> None:
    table = _table(seq_window=8)
    put(table, 0)
    assert not put(table, 100) and put(table, 101)
    t = table.senders["a"]
    assert (t.seq_resyncs, t.lost_batches, t.suspect_messages) == (1, 1, 1)
    assert not put(table, 101) and put(table, 102)


def test_older_than_the_window_is_stale_not_stored_twice() -> None:
    table = _table(seq_window=4)
    for s in range(10):
        put(table, s)
    assert not put(table, 3)
    assert table.counters.rejects == {"stale_seq": 1}
    assert table.storage.size == 20


def test_a_restart_is_a_new_epoch_and_seq_0_alone_is_not() -> None:
    table = _table()
    for s in range(5):
        put(table, s)
    assert not put(table, 0)  # same epoch: a duplicate, not a restart
    t = table.senders["a"]
    assert (t.restarts, t.duplicate_batches) == (0, 1)
    assert put(table, 0, epoch=E + 1) and put(table, 1, epoch=E + 1)
    assert (t.restarts, t.lost_batches) == (1, 0)
    assert put(table, 3, epoch=E + 2)  # a restart counts from 0: 0..2 lost
    assert (t.restarts, t.lost_batches) == (2, 3)


def test_a_forged_epoch_does_not_reset_the_real_senders_accounting() -> None:
    table = _table()
    for s in range(5):
        put(table, s)
    put(table, 0, epoch=666)  # somebody else, under a's name
    assert not put(table, 3)  # the real process's window is intact
    assert put(table, 5) and put(table, 6)
    t = table.senders["a"]
    assert (t.lost_batches, t.duplicate_batches, t.restarts) == (0, 1, 1)


def test_only_the_last_epochs_are_kept() -> None:
    t = SenderTrack()
    for e in range(EPOCHS_KEPT + 3):
        assert t.admit(e, 0, window=8) == "new"
    assert list(t.epochs) == list(range(3, EPOCHS_KEPT + 3))


def test_baselines_survive_a_snapshot_and_restore(tmp_path: Path) -> None:
    table = _table()
    for s in (0, 1, 2, 5, 6):  # 3 and 4 missing
        put(table, s)
    put(table, 0, sender="b", epoch=9)
    write_snapshot(table.storage, tmp_path, extra=table.snapshot_extra())
    again = _table()
    path, meta, problems = restore_latest(tmp_path, again.storage)
    assert path is not None and not problems
    again.restored(meta["extra"])
    assert not put(again, 6)  # still a duplicate after the restart
    assert put(again, 3)  # still known to be missing: late, taken off the lost count
    assert put(again, 7)
    assert not put(again, 0, sender="b", epoch=9)
    t = again.senders["a"]
    assert (t.lost_batches, t.late_batches, t.duplicate_batches, t.restarts) == (1, 1, 1, 0)
    assert again.counters.inserted_transitions == table.counters.inserted_transitions + 4
