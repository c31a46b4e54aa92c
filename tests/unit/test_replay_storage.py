"""Storage alone: FIFO order, wrap-around, observations stored once, snapshots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusionrl.core.spec import PREV_NONE
from fusionrl.core.wire import Transitions
from fusionrl.replay.snapshot import (
    SnapshotMismatch,
    complete_snapshots,
    load_snapshot,
    restore_latest,
    write_snapshot,
)
from fusionrl.replay.storage import Storage


class Episodes:
    """Makes transitions whose observations are unique per (episode, step), remembering them."""

    def __init__(self, seed: int = 0, sensors: int = 3, beams: int = 128) -> None:
        self.rng = np.random.default_rng(seed)
        self.obs: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.shape = (sensors, beams)

    def observation(self, eid: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        if (eid, step) not in self.obs:
            scans = self.rng.integers(0, 5601, self.shape).astype(np.uint16)
            present = self.rng.random(self.shape[0]) < 0.8
            self.obs[(eid, step)] = (scans, present)
        return self.obs[(eid, step)]

    def batch(self, rows: list[tuple[int, int, bool]]) -> Transitions:
        """rows: (episode_id, step, ends_here); reward encodes (eid, step) for checking."""
        t = Transitions.empty(len(rows), sensors=self.shape[0], beams=self.shape[1])
        for i, (eid, step, ends) in enumerate(rows):
            t.scans_mm[i], t.present[i] = self.observation(eid, step)
            t.next_scans_mm[i], t.next_present[i] = self.observation(eid, step + 1)
            t.episode_id[i], t.episode_step[i] = eid, step
            t.reward[i] = eid * 1000 + step
            t.terminated[i] = ends
            t.action[i] = (eid + step) % 7
        return t

    def check(self, storage: Storage) -> None:
        """Every stored transition's s and s' are exactly what was inserted."""
        got = storage.all()
        for i in range(len(got)):
            eid, step = int(got.episode_id[i]), int(got.episode_step[i])
            s, p = self.obs[(eid, step)]
            ns, npres = self.obs[(eid, step + 1)]
            np.testing.assert_array_equal(got.scans_mm[i], s)
            np.testing.assert_array_equal(got.present[i], p)
            np.testing.assert_array_equal(got.next_scans_mm[i], ns)
            np.testing.assert_array_equal(got.next_present[i], npres)


def episode_rows(
    n_episodes: int, length: int, *, first_eid: int = 0
) -> list[tuple[int, int, bool]]:
    return [(first_eid + e, s, s == length - 1) for e in range(n_episodes) for s in range(length)]


def test_fifo_order_and_wrap_around() -> None:
    eps = Episodes()
    st = Storage(10, sensors=3, beams=128)
    rows = episode_rows(5, 5)  # 25 transitions
    for k in range(0, 25, 3):
        st.insert(eps.batch(rows[k : k + 3]))
    assert st.size == 10
    assert st.head == 15 and st.tail == 25
    got = st.all()
    expected = [eid * 1000 + step for eid, step, _ in rows[15:]]
    assert got.reward.tolist() == expected  # oldest first, the first 15 evicted
    eps.check(st)


def test_observations_are_stored_once_per_episode_step() -> None:
    eps = Episodes()
    st = Storage(1000)
    st.insert(eps.batch(episode_rows(4, 10)))
    # 40 transitions of 4 episodes: 40 next observations + 4 first observations.
    assert st.rows_allocated == 44
    eps.check(st)


def test_next_observation_references_across_the_wrap_and_episode_ends() -> None:
    """Tiny rings that wrap many times; episodes end mid-batch, batches cut episodes."""
    eps = Episodes(seed=1, sensors=1, beams=4)
    st = Storage(16, obs_rows=20, sensors=1, beams=4)
    rows = episode_rows(40, 7)
    for k in range(0, len(rows), 5):
        st.insert(eps.batch(rows[k : k + 5]))
        eps.check(st)
    assert st.rows_allocated > 5 * st.obs_rows  # the observation ring wrapped
    assert st.size == 16
    # A new episode starts with its own observation, never the previous one's final s'.
    got = st.all()
    starts = np.nonzero(got.episode_step == 0)[0]
    assert starts.size > 0
    for i in starts[starts > 0]:
        assert not np.array_equal(got.scans_mm[i], got.next_scans_mm[i - 1])


def test_interleaved_episodes_of_several_senders() -> None:
    eps = Episodes(seed=2, sensors=1, beams=8)
    st = Storage(64, obs_rows=100, sensors=1, beams=8)  # link window 36 rows > 12 per message
    # K=4 arenas per actor, transitions interleaved as an actor publishes them.
    for t0 in range(0, 30, 3):
        for sender, base in (("a", 0), ("b", 100)):
            rows = [(base + env, t, t == 29) for t in range(t0, t0 + 3) for env in range(4)]
            st.insert(eps.batch(rows), sender=sender)
            eps.check(st)
    # Continuations across messages reuse rows: 8 episodes x (30 steps + 1 first obs) rows.
    assert st.rows_allocated == 8 * 31


def test_a_gap_in_an_episode_stores_a_fresh_observation() -> None:
    eps = Episodes(seed=3, sensors=1, beams=4)
    st = Storage(32, sensors=1, beams=4)
    st.insert(eps.batch([(0, 0, False), (0, 1, False)]))
    st.insert(eps.batch([(0, 3, False), (0, 4, False)]))  # step 2 was lost
    assert st.rows_allocated == 3 + 3
    eps.check(st)


def test_a_continuation_with_different_bytes_is_not_linked() -> None:
    eps = Episodes(seed=4, sensors=1, beams=4)
    st = Storage(32, sensors=1, beams=4)
    st.insert(eps.batch([(0, 0, False)]))
    bad = eps.batch([(0, 1, False)])
    bad.scans_mm[0] += 1  # claims to continue but its s differs from the stored s'
    st.insert(bad)
    assert st.rows_allocated == 2 + 2
    np.testing.assert_array_equal(st.all().scans_mm[1], bad.scans_mm[0])


def test_short_episodes_evict_for_rows_but_never_point_at_recycled_rows() -> None:
    eps = Episodes(seed=5, sensors=1, beams=4)
    st = Storage(20, obs_rows=22, sensors=1, beams=4)
    for k in range(30):
        st.insert(eps.batch([(k * 3 + j, 0, True) for j in range(3)]))  # one-step episodes
        eps.check(st)
        if st.tail >= 20:
            assert st.size >= st.guaranteed_size
    assert st.evicted_for_rows > 0
    assert st.size <= 11


def test_a_batch_larger_than_the_table_keeps_its_newest() -> None:
    eps = Episodes(seed=6, sensors=1, beams=4)
    st = Storage(8, sensors=1, beams=4)
    rows = episode_rows(3, 10)
    st.insert(eps.batch(rows))
    assert st.size == 8
    assert st.all().reward.tolist() == [eid * 1000 + s for eid, s, _ in rows[-8:]]
    eps.check(st)


def test_gather_rejects_offsets_outside_the_table() -> None:
    st = Storage(8, sensors=1, beams=4)
    st.insert(Episodes(sensors=1, beams=4).batch([(0, 0, False)]))
    with pytest.raises(IndexError):
        st.gather(np.array([1]))


def test_bad_geometry_is_rejected_with_its_values() -> None:
    with pytest.raises(ValueError, match="link_window_rows=9 must be in 0..obs_rows-2=8"):
        Storage(8, obs_rows=10, link_window_rows=9)


def test_snapshot_round_trip_restores_newest_complete(tmp_path: Path) -> None:
    eps = Episodes(seed=7, sensors=1, beams=4)
    st = Storage(16, sensors=1, beams=4)
    st.insert(eps.batch(episode_rows(2, 5)))
    first, _ = write_snapshot(st, tmp_path, extra={"inserted_transitions": 10})
    st.insert(eps.batch(episode_rows(3, 4, first_eid=10)))
    second, seconds = write_snapshot(st, tmp_path, extra={"inserted_transitions": 22})
    assert seconds >= 0 and complete_snapshots(tmp_path) == [second, first]
    # A crashed writer's leftovers: a temporary folder and a snapshot without its marker.
    (tmp_path / ".snapshot-9.tmp-1").mkdir()
    broken = tmp_path / "snapshot-9999999999999999"
    broken.mkdir()
    (broken / "meta.json").write_text("{}")

    fresh = Storage(16, sensors=1, beams=4)
    path, meta, problems = restore_latest(tmp_path, fresh)
    assert path == second and problems == [] and meta["extra"]["inserted_transitions"] == 22
    assert not (tmp_path / ".snapshot-9.tmp-1").exists()
    assert (fresh.head, fresh.tail, fresh.size) == (st.head, st.tail, st.size)
    eps.check(fresh)
    before = st.all()
    after = fresh.all()
    for name in ("reward", "action", "episode_id", "episode_step", "scans_mm", "next_scans_mm"):
        np.testing.assert_array_equal(getattr(before, name), getattr(after, name))
    # The restored table keeps working (chains start afresh).
    fresh.insert(eps.batch(episode_rows(1, 3, first_eid=50)))
    eps.check(fresh)


def test_a_damaged_snapshot_falls_back_to_the_older_one(tmp_path: Path) -> None:
    eps = Episodes(seed=8, sensors=1, beams=4)
    st = Storage(16, sensors=1, beams=4)
    st.insert(eps.batch(episode_rows(1, 4)))
    older, _ = write_snapshot(st, tmp_path)
    st.insert(eps.batch(episode_rows(1, 4, first_eid=5)))
    newer, _ = write_snapshot(st, tmp_path)
    (newer / "scans_mm.npy").write_bytes((newer / "scans_mm.npy").read_bytes()[:-8])
    fresh = Storage(16, sensors=1, beams=4)
    path, _, problems = restore_latest(tmp_path, fresh)
    assert path == older and len(problems) == 1 and "truncated" in problems[0]
    assert fresh.size == 4
    eps.check(fresh)


def test_a_snapshot_of_another_geometry_refuses_to_load(tmp_path: Path) -> None:
    st = Storage(16, sensors=1, beams=4)
    st.insert(Episodes(sensors=1, beams=4).batch([(0, 0, False)]))
    path, _ = write_snapshot(st, tmp_path)
    meta = json.loads((path / "meta.json").read_text())
    assert meta["capacity"] == 16
    with pytest.raises(SnapshotMismatch, match="capacity=16 \\(table: 32\\)"):
        restore_latest(tmp_path, Storage(32, sensors=1, beams=4))


def test_snapshot_files_load_without_pickle(tmp_path: Path) -> None:
    st = Storage(4, sensors=1, beams=4)
    st.insert(Episodes(sensors=1, beams=4).batch([(0, 0, False)]))
    path, _ = write_snapshot(st, tmp_path)
    for f in path.glob("*.npy"):
        np.load(f, allow_pickle=False)


# ---- the previous actions (wire.Transitions.prev_action) -------------------------------------
def _prev_of(eid: int, step: int) -> tuple[int, int]:
    """The previous actions that Episodes' batches would carry: PREV_NONE at step 0, then the
    action of the step before (Episodes acts (eid + step) % 7)."""
    return (PREV_NONE if step == 0 else (eid + step - 1) % 7, (eid + step) % 7)


def _with_prev(t: Transitions) -> Transitions:
    pairs = [_prev_of(int(e), int(s)) for e, s in zip(t.episode_id, t.episode_step, strict=True)]
    t.prev_action = np.array(pairs, dtype=np.uint8).reshape(len(t), 2)
    return t


def test_the_previous_actions_are_stored_and_sampled_through_the_wrap() -> None:
    eps = Episodes(seed=9, sensors=1, beams=4)
    st = Storage(10, obs_rows=14, sensors=1, beams=4)
    assert not st.has_prev_action
    st.insert(eps.batch(episode_rows(1, 3)))
    assert st.all().prev_action is None  # none stored yet: samples carry none
    rows = episode_rows(6, 5, first_eid=10)  # 30 transitions: the table wraps three times
    for k in range(0, len(rows), 4):
        st.insert(_with_prev(eps.batch(rows[k : k + 4])))
        got = st.all()
        assert got.prev_action is not None and got.prev_action.dtype == np.uint8
        want = [
            (PREV_NONE, PREV_NONE) if e < 10 else _prev_of(e, s)
            for e, s in zip(got.episode_id.tolist(), got.episode_step.tolist(), strict=True)
        ]
        assert got.prev_action.tolist() == [list(w) for w in want]
    assert st.has_prev_action and st.size == 10 and st.head == 23
    # a draw in any order reads its own rows
    offsets = np.array([9, 0, 4, 4])
    part, whole = st.gather(offsets).prev_action, st.all().prev_action
    assert part is not None and whole is not None
    np.testing.assert_array_equal(part, whole[offsets])
    eps.check(st)


def test_a_batch_without_previous_actions_after_one_with_them_reads_prev_none() -> None:
    eps = Episodes(seed=10, sensors=1, beams=4)
    st = Storage(32, sensors=1, beams=4)
    st.insert(_with_prev(eps.batch([(0, 0, False), (0, 1, False)])))
    st.insert(eps.batch([(0, 2, False), (0, 3, True)]))
    got = st.all().prev_action
    assert got is not None
    assert got.tolist() == [[PREV_NONE, 0], [0, 1], [PREV_NONE, PREV_NONE], [PREV_NONE, PREV_NONE]]


def test_a_batch_larger_than_a_chunk_keeps_its_previous_actions() -> None:
    eps = Episodes(seed=11, sensors=1, beams=4)
    st = Storage(8, sensors=1, beams=4)  # inserted in pieces of at most max_chunk
    rows = episode_rows(3, 10)
    assert len(rows) > st.max_chunk
    st.insert(_with_prev(eps.batch(rows)))
    got = st.all()
    assert got.prev_action is not None
    assert got.prev_action.tolist() == [list(_prev_of(e, s)) for e, s, _ in rows[-8:]]


def test_snapshots_keep_the_previous_actions_and_whether_any_were_stored(tmp_path: Path) -> None:
    eps = Episodes(seed=12, sensors=1, beams=4)
    st = Storage(16, sensors=1, beams=4)
    st.insert(eps.batch(episode_rows(1, 3)))
    st.insert(_with_prev(eps.batch(episode_rows(2, 4, first_eid=5))))
    path, _ = write_snapshot(st, tmp_path)
    assert json.loads((path / "meta.json").read_text())["has_prev_action"] is True
    fresh = Storage(16, sensors=1, beams=4)
    restore_latest(tmp_path, fresh)
    assert fresh.has_prev_action
    restored = fresh.all().prev_action
    assert restored is not None
    np.testing.assert_array_equal(restored, st.all().prev_action)
    for name in ("prev_action", "next_prev_action"):
        np.testing.assert_array_equal(fresh.fields[name], st.fields[name])
    # a table whose previous actions are all "none" still carries them: the data alone cannot tell
    only_none = Storage(16, sensors=1, beams=4)
    first = eps.batch([(40, 0, True)])
    first.prev_action = np.full((1, 2), PREV_NONE, np.uint8)
    only_none.insert(first)
    path, _ = write_snapshot(only_none, tmp_path / "b")
    back = Storage(16, sensors=1, beams=4)
    load_snapshot(path, back)
    restored = back.all().prev_action
    assert back.has_prev_action and restored is not None and restored.tolist() == [[7, 7]]
    # and a table that never held them restores without them
    plain = Storage(16, sensors=1, beams=4)
    plain.insert(eps.batch([(41, 0, True)]))
    path, _ = write_snapshot(plain, tmp_path / "c")
    back = Storage(16, sensors=1, beams=4)
    back.has_prev_action = True  # whatever it held before, the snapshot says
    load_snapshot(path, back)
    assert not back.has_prev_action and back.all().prev_action is None


def test_a_snapshot_from_before_the_previous_actions_loads_them_as_none(tmp_path: Path) -> None:
    eps = Episodes(seed=13, sensors=1, beams=4)
    st = Storage(16, sensors=1, beams=4)
    st.insert(_with_prev(eps.batch(episode_rows(2, 3))))
    path, _ = write_snapshot(st, tmp_path)
    meta = json.loads((path / "meta.json").read_text())
    del meta["has_prev_action"]
    for name in ("prev_action", "next_prev_action"):
        del meta["lengths"][name]
        (path / f"{name}.npy").unlink()
    (path / "meta.json").write_text(json.dumps(meta))
    old = Storage(16, sensors=1, beams=4)
    old.fields["prev_action"][:] = 3  # whatever the table held: the load overwrites it
    load_snapshot(path, old)
    assert not old.has_prev_action and old.all().prev_action is None and old.size == 6
    assert (old.fields["prev_action"] == PREV_NONE).all()
    assert (old.fields["next_prev_action"] == PREV_NONE).all()
    eps.check(old)
    # the table goes on, and a batch that carries them is sampled with them
    old.insert(_with_prev(eps.batch([(20, 0, False)])))
    got = old.all().prev_action
    assert got is not None and got.tolist()[-2:] == [[7, 7], [7, 20 % 7]]
