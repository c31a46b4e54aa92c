"""Prioritized replay alone: the sum tree, the sampler over FIFO slots, IS weights, the table."""

from __future__ import annotations

import queue

import numpy as np
import pytest

from fusionrl.core.config import ConfigError, ReplayConfig, load_settings
from fusionrl.core.wire import Header, Priorities, Transitions, encode_priorities
from fusionrl.replay.sampling import PrioritizedSampler
from fusionrl.replay.storage import Storage
from fusionrl.replay.sumtree import SumTree
from fusionrl.replay.table import Table


# ---- the sum tree -------------------------------------------------------------------------
def test_sum_tree_totals_and_prefix_search_by_hand() -> None:
    tree = SumTree(5)  # 8 leaves, 3 of them never used
    tree.update(np.array([0, 1, 2, 3]), np.array([1.0, 2.0, 3.0, 4.0]))
    assert tree.total == 10.0
    np.testing.assert_array_equal(tree.get(np.arange(5)), [1, 2, 3, 4, 0])
    # prefix sums 1 | 3 | 6 | 10: a mass falls in the slot whose interval holds it
    masses = np.array([0.0, 0.99, 1.0, 2.9, 3.0, 5.99, 6.0, 9.99])
    np.testing.assert_array_equal(tree.find(masses), [0, 0, 1, 1, 2, 2, 3, 3])
    # at or past the total (rounding), the search still ends on a slot of priority > 0
    np.testing.assert_array_equal(tree.find(np.array([10.0, 11.0])), [3, 3])
    tree.update(np.array([3]), 0.0)
    np.testing.assert_array_equal(tree.find(np.array([6.0, 100.0])), [2, 2])
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update(np.array([0]), -1.0)
    with pytest.raises(IndexError, match="outside 0..4"):
        tree.update(np.array([5]), 1.0)


def test_sum_tree_stays_consistent_over_many_batched_updates_with_duplicates() -> None:
    rng = np.random.default_rng(0)
    tree = SumTree(1000)
    for _ in range(200):
        slots = rng.integers(0, 1000, 64)  # duplicates included
        tree.update(slots, rng.random(64) * 10)
    leaves = tree.get(np.arange(1000))
    assert tree.total == pytest.approx(leaves.sum(), rel=1e-12)


def test_sum_tree_of_one_slot() -> None:
    tree = SumTree(1)
    tree.update(np.array([0]), 2.5)
    assert tree.total == 2.5
    np.testing.assert_array_equal(tree.sample(4, np.random.default_rng(0)), [0, 0, 0, 0])
    with pytest.raises(ValueError, match="total priority 0"):
        SumTree(3).sample(1, np.random.default_rng(0))


def test_sampling_frequencies_are_proportional_to_priority() -> None:
    tree = SumTree(10)
    p = np.arange(1.0, 11.0)  # 1..10
    tree.update(np.arange(10), p)
    n = 200_000
    counts = np.bincount(tree.sample(n, np.random.default_rng(1), strata=32), minlength=10)
    expected = n * p / p.sum()
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 9 degrees of freedom: the 99.9th percentile of chi-square is about 27.9 (stratified
    # draws vary less than independent ones, so this is a loose bound)
    assert chi2 < 27.9
    # after an update the draws follow the new priorities: slot 0 now holds 100 / 154
    tree.update(np.array([0]), 100.0)
    share = np.mean(tree.sample(n, np.random.default_rng(2), strata=32) == 0)
    assert share == pytest.approx(100 / 154, abs=0.01)


def test_every_minibatch_is_stratified_over_the_whole_table() -> None:
    tree = SumTree(64)
    tree.update(np.arange(64), 1.0)
    slots = tree.sample(4 * 16, np.random.default_rng(0), strata=16).reshape(4, 16)
    # each minibatch of 16 takes one slot from each quarter-of-a-quarter of the table
    for batch in slots:
        np.testing.assert_array_equal(batch // 4, np.arange(16))


# ---- the sampler over FIFO slots -----------------------------------------------------------
def _sampler(capacity: int, **kw: float) -> PrioritizedSampler:
    return PrioritizedSampler(capacity, **{"alpha": 1.0, "eps": 1.0, **kw})  # type: ignore[arg-type]


def test_new_transitions_get_the_max_priority_and_overwrites_replace_it() -> None:
    ps = _sampler(4)
    ps.track(head_before=0, tail_before=0, head=0, tail=4)
    np.testing.assert_array_equal(ps.tree.get(np.arange(4)), [1, 1, 1, 1])
    assert ps.update(np.array([0, 1]), np.array([1.0, 7.0]), head=0, tail=4) == (2, 0)
    np.testing.assert_array_equal(ps.tree.get(np.arange(4)), [2, 8, 1, 1])  # |td| + eps
    assert ps.max_priority == 8.0
    # FIFO: transitions 4 and 5 overwrite slots 0 and 1 and take the max priority, 8
    ps.track(head_before=0, tail_before=4, head=2, tail=6)
    np.testing.assert_array_equal(ps.tree.get(np.arange(4)), [8, 8, 1, 1])
    # an update for transition 1, overwritten by 5, is stale: slot 1 keeps 5's priority
    assert ps.update(np.array([1, 5]), np.array([0.0, 3.0]), head=2, tail=6) == (1, 1)
    np.testing.assert_array_equal(ps.tree.get(np.arange(4)), [8, 4, 1, 1])
    # and one for an index never stored (a replay that restarted) too
    assert ps.update(np.array([6]), np.array([0.0]), head=2, tail=6) == (0, 1)


def test_slots_evicted_without_being_refilled_drop_to_zero() -> None:
    ps = _sampler(4)
    ps.track(head_before=0, tail_before=0, head=0, tail=4)
    # one insert that evicted three (the row ring's cause): only slot 0 is refilled
    ps.track(head_before=0, tail_before=4, head=3, tail=5)
    np.testing.assert_array_equal(ps.tree.get(np.arange(4)), [1, 0, 0, 1])
    index, _ = ps.sample(1000, head=3, tail=5)
    assert set(index.tolist()) == {3, 4}


def test_priorities_follow_the_storage_through_row_evictions() -> None:
    # one-step episodes store two rows each, so the row ring evicts before the slots wrap
    storage = Storage(8, obs_rows=10)
    ps = _sampler(8)
    for k in range(12):
        t = Transitions.empty(3)
        t.episode_id[:] = np.arange(3) + 10 * k
        t.terminated[:] = True
        head, tail = storage.head, storage.tail
        storage.insert(t, sender="a")
        ps.track(head_before=head, tail_before=tail, head=storage.head, tail=storage.tail)
        live = set((np.arange(storage.head, storage.tail) % 8).tolist())
        assert set(np.flatnonzero(ps.tree.get(np.arange(8)) > 0).tolist()) == live
    assert storage.evicted_for_rows > 0 and storage.size < 8
    index, _ = ps.sample(500, head=storage.head, tail=storage.tail)
    assert index.min() >= storage.head and index.max() < storage.tail


def test_importance_weights_by_hand() -> None:
    ps = _sampler(4, beta=0.5, beta_final=0.5)
    ps.track(head_before=0, tail_before=0, head=0, tail=4)
    ps.update(np.arange(4), np.array([0.0, 1.0, 3.0, 7.0]), head=0, tail=4)  # p = 1, 2, 4, 8
    p = np.array([1.0, 2.0, 4.0, 8.0])
    w_all = (4 * p / p.sum()) ** -0.5  # (N P(i))^-beta
    index, w = ps.sample(8, head=0, tail=4, batch_size=4)
    assert w.dtype == np.float32
    for rows, ws in zip(index.reshape(2, 4), w.reshape(2, 4), strict=True):
        expected = w_all[rows] / w_all[rows].max()  # divided by the minibatch's largest
        np.testing.assert_allclose(ws, expected, rtol=1e-6)
        assert ws.max() == 1.0
    # equal priorities: every weight is exactly 1, whatever beta
    flat = _sampler(4, beta=0.9, beta_final=0.9)
    flat.track(head_before=0, tail_before=0, head=0, tail=4)
    np.testing.assert_array_equal(flat.sample(16, head=0, tail=4)[1], np.ones(16))


def test_beta_anneals_linearly_over_the_learners_budget() -> None:
    ps = _sampler(4, beta=0.4, beta_final=1.0)
    assert ps.beta == pytest.approx(0.4)
    ps.set_progress(250, 1000)
    assert ps.beta == pytest.approx(0.55)
    ps.set_progress(5000, 1000)
    assert ps.beta == pytest.approx(1.0)


def test_bad_sampler_settings_name_the_setting() -> None:
    with pytest.raises(ValueError, match="priority_alpha=1.5"):
        PrioritizedSampler(4, alpha=1.5)
    with pytest.raises(ValueError, match="priority_eps=0"):
        PrioritizedSampler(4, eps=0.0)


@pytest.mark.parametrize(
    ("replay", "field"),
    [
        ({"sampling": "rank"}, "replay.sampling"),
        ({"priority_alpha": 1.5}, "replay.priority_alpha"),
        ({"priority_beta": -0.1}, "replay.priority_beta"),
        ({"priority_eps": 0.0}, "replay.priority_eps"),
        ({"priority_beta": 0.8, "priority_beta_final": 0.5}, "priority_beta_final=0.5"),
    ],
)
def test_bad_priority_settings_fail_naming_the_field(replay: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(overrides={"replay": replay})
    assert field in str(info.value)


# ---- the table ----------------------------------------------------------------------------
def _table(**kw: object) -> Table:
    return Table(ReplayConfig(**{"capacity": 100, "min_size_to_sample": 10, **kw}))


def _insert(table: Table, seq: int, n: int) -> None:
    t = Transitions.empty(n)
    t.episode_id[:] = np.arange(n) + 1000 * seq
    t.episode_step[:] = 0
    table.insert(Header(kind=1, sender="a", seq=seq, count=n, sensors=3, beams=128), t)


def test_a_uniform_table_samples_as_before() -> None:
    table = _table()
    _insert(table, 0, 40)
    got = table.sample(32, wait_s=0.0)
    assert isinstance(got, Transitions)
    assert got.sample_index is None and got.sample_weight is None
    assert table.priorities is None


def test_a_prioritized_table_follows_the_learners_priorities() -> None:
    table = _table(sampling="prioritized", priority_alpha=1.0)
    _insert(table, 0, 40)
    got = table.sample(64, wait_s=0.0, batch_size=32)
    assert isinstance(got, Transitions) and got.sample_index is not None
    assert got.sample_weight is not None
    np.testing.assert_array_equal(got.sample_weight, 1.0)  # all at the max priority
    # the sampled index names the transition: episode ids were 0..39 in insert order
    np.testing.assert_array_equal(got.episode_id, got.sample_index)
    hot = np.arange(5, dtype=np.uint64)
    td = np.where(np.arange(40) < 5, 100.0, 0.0).astype(np.float32)
    header = Header(kind=3, sender="learner", seq=0, count=40, sensors=0, beams=0)
    table.update_priorities(header, Priorities(np.arange(40, dtype=np.uint64), td, 500, 1000))
    assert table.counters.priority_updates_applied == 40
    assert table.priorities is not None and table.priorities.beta == pytest.approx(0.7)
    got = table.sample(320, wait_s=0.0, batch_size=32)
    assert isinstance(got, Transitions) and got.sample_index is not None
    assert np.isin(got.sample_index, hot).mean() > 0.99
    # a later message after a gap in seq: counted lost; an evicted index: counted stale
    _insert(table, 1, 90)  # capacity 100: transitions 0..29 are gone
    stale = Header(kind=3, sender="learner", seq=3, count=2, sensors=0, beams=0)
    table.update_priorities(
        stale, Priorities(np.array([0, 129], np.uint64), np.ones(2, np.float32), 600, 1000)
    )
    c = table.counters
    assert (c.priority_messages, c.priority_messages_lost) == (2, 2)
    assert (c.priority_updates_applied, c.priority_updates_stale) == (41, 1)


def test_malformed_priority_messages_are_counted_and_dropped() -> None:
    from fusionrl.replay.service import _apply_priorities

    table = _table(sampling="prioritized")
    _insert(table, 0, 20)
    good = encode_priorities(
        Priorities(np.arange(3, dtype=np.uint64), np.full(3, 2.0, np.float32), 1, 10),
        sender="learner",
        seq=0,
    )
    nan = encode_priorities(
        Priorities(np.arange(3, dtype=np.uint64), np.full(3, np.nan, np.float32), 1, 10),
        sender="learner",
        seq=1,
    )
    updates: queue.Queue[bytes] = queue.Queue()
    for payload in (b"rubbish", good[:-1], nan, good):
        updates.put(payload)
    _apply_priorities(updates, table)
    assert table.counters.rejects == {
        "priorities_truncated": 1,
        "priorities_bad_size": 1,
        "priorities_bad_priority": 1,
    }
    assert table.counters.priority_updates_applied == 3
    assert updates.empty()


def test_a_restored_prioritized_table_starts_at_the_max_priority() -> None:
    table = _table(sampling="prioritized", priority_alpha=1.0)
    _insert(table, 0, 20)
    assert table.priorities is not None
    table.priorities.tree.clear()  # what a fresh table holds before restore_... runs
    table.restored({"inserted_transitions": 20})
    np.testing.assert_array_equal(table.priorities.tree.get(np.arange(20)), 1.0)
    assert table.priorities.tree.total == 20.0
