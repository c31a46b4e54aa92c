"""The greedy policy's loops (fusionrl/evaluation/:LoopBook): revisits of an observation-action
pair, episodes that fail in a loop, and in a collision loop."""

from __future__ import annotations

import numpy as np

from fusionrl.evaluation import LOOP_WINDOW, EvalResult, LoopBook


def _scan(value: float) -> np.ndarray:
    return np.full((3, 128), value, dtype=np.float32)


def _run(book: LoopBook, scans: list[np.ndarray], actions: list[int], hits: list[bool]) -> None:
    present = np.ones((1, 3), dtype=bool)
    for s, a, h in zip(scans, actions, hits, strict=True):
        book.step(np.array([True]), s[None], present, np.array([a]), np.array([h]))


def test_a_two_step_cycle_is_a_loop_and_its_revisits_are_counted() -> None:
    book = LoopBook(1)
    n = 30
    _run(
        book, [_scan(1.0 + 0.5 * (k % 2)) for k in range(n)], [k % 2 for k in range(n)], [False] * n
    )
    assert book.revisits[0] == n - 2  # all but the first visit of each of the two pairs
    loops, collision_loops = book.loops(np.array([False]))
    assert loops[0] and not collision_loops[0]
    assert not book.loops(np.array([True]))[0][0]  # a success is never a loop


def test_pressing_on_a_wall_is_a_collision_loop() -> None:
    book = LoopBook(1)
    _run(book, [_scan(0.2)] * LOOP_WINDOW, [2] * LOOP_WINDOW, [True] * LOOP_WINDOW)
    loops, collision_loops = book.loops(np.array([False]))
    assert loops[0] and collision_loops[0] and book.collisions[0] == LOOP_WINDOW


def test_a_wandering_episode_is_no_loop() -> None:
    book = LoopBook(1)
    n = 40
    _run(book, [_scan(0.5 + 0.01 * k) for k in range(n)], [k % 7 for k in range(n)], [False] * n)
    assert book.revisits[0] == 0
    assert not book.loops(np.array([False]))[0][0]
    short = LoopBook(1)  # fewer steps than the window: no verdict of a loop
    _run(short, [_scan(1.0)] * 5, [0] * 5, [False] * 5)
    assert not short.loops(np.array([False]))[0][0]


def test_the_same_scans_with_another_action_or_a_missing_sensor_differ() -> None:
    book = LoopBook(1)
    present = np.ones((1, 3), dtype=bool)
    live = np.array([True])
    book.step(live, _scan(1.0)[None], present, np.array([0]), np.array([False]))
    book.step(live, _scan(1.0)[None], present, np.array([1]), np.array([False]))
    gone = present.copy()
    gone[0, 2] = False
    book.step(live, _scan(1.0)[None], gone, np.array([0]), np.array([False]))
    book.step(live, _scan(1.004)[None], present, np.array([0]), np.array([False]))  # same cm
    assert book.revisits[0] == 1
    book.step(np.array([False]), _scan(1.0)[None], present, np.array([0]), np.array([False]))
    assert book.revisits[0] == 1  # an ended episode is not counted


def test_the_record_keeps_the_loops_and_old_records_still_load() -> None:
    r = EvalResult(
        returns=np.array([-1.0, -2.0]),
        successes=np.array([True, False]),
        final_distances=np.array([0.01, 0.5]),
        lengths=np.array([10, 100]),
        revisits=np.array([0, 60]),
        collisions=np.array([0, 3]),
        loops=np.array([False, True]),
        collision_loops=np.array([False, True]),
    )
    s = r.summary()
    assert s["revisit_share"] == 60 / 110 and s["loop_rate"] == 0.5
    assert s["collision_loop_rate"] == 0.5 and s["mean_collisions"] == 1.5
    back = EvalResult.from_dict(r.to_dict())
    assert back.summary() == s
    old = r.to_dict()
    for key in ("revisits", "collisions", "loops", "collision_loops"):
        del old[key]
    assert "loop_rate" not in EvalResult.from_dict(old).summary()
