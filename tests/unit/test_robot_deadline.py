"""Each lidar's learned fusion deadline (fusionrl.robot.deadline), pure logic with synthetic
arrivals, its settings, and the policy node's real-time loop waiting on it."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from fusionrl.core.config import ConfigError
from fusionrl.robot.config import build_config
from fusionrl.robot.deadline import LinkDeadlines

TICK = 0.1
WAIT = 0.05


def _feed(d: LinkDeadlines, ticks: Iterable[dict[int, float]], *, first_tick: int = 100) -> int:
    """One tick per item, ``{sensor: delay after the tick opened}`` of the scans that come, in
    the order of their delays; each tick decided after its scans came (all used); returns the
    next tick."""
    tick = first_tick
    for arrivals in ticks:
        open_s = tick * TICK
        for sensor, delay in sorted(arrivals.items(), key=lambda kv: kv[1]):
            d.arrival(sensor, capture_s=open_s + 0.0005, arrival_s=open_s + delay)
        d.decided(tick)
        tick += 1
    return tick


def _until(d: LinkDeadlines, tick: int) -> list[float]:
    """until_s as offsets after the tick's opening."""
    return [u - tick * TICK for u in d.until_s(tick)]


def test_warm_up_waits_wait_s() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT, warmup=10)
    tick = _feed(d, [{0: 0.001, 1: 0.002}] * 9)
    d.arrival(0, capture_s=tick * TICK, arrival_s=tick * TICK + 0.001)
    assert _until(d, tick)[1] == pytest.approx(WAIT) and d.observations(1) == 9
    tick = _feed(d, [{0: 0.001, 1: 0.002}], first_tick=tick + 1)
    assert d.offset_s(1) == pytest.approx(0.001 + d.margin_s)
    assert d.offset_s(2) == WAIT  # a lidar that never sent has nothing learned


def test_a_lossy_link_is_waited_for_a_few_ms_after_the_ticks_first_scan() -> None:
    rng = np.random.default_rng(0)
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    ticks = []
    for _ in range(600):  # corner 1 30% lost, 1 ms after the robot's scan when it comes
        base = 0.002 + rng.exponential(0.001)
        arrivals = {0: base}
        if rng.random() >= 0.3:
            arrivals[1] = base + 0.001 + rng.exponential(0.0002)
        ticks.append(arrivals)
    tick = _feed(d, ticks, first_tick=1000)
    assert 0.002 <= d.offset_s(1) <= 0.005
    assert d.late[1] == 0
    d.arrival(0, capture_s=tick * TICK, arrival_s=tick * TICK + 0.004)
    until = _until(d, tick)
    assert until[1] == pytest.approx(0.004 + d.offset_s(1))  # from the first scan's arrival
    assert until[0] == pytest.approx(0.004 + d.offset_s(0))


def test_a_hiccup_that_delays_the_whole_tick_moves_its_deadlines_and_lifts_none() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    tick = _feed(d, [{0: 0.002, 1: 0.003, 2: 0.003}] * 200)
    before = [d.offset_s(i) for i in range(3)]
    tick = _feed(d, [{0: 0.030, 1: 0.031, 2: 0.031}] * 5, first_tick=tick)  # machine busy
    assert [d.offset_s(i) for i in range(3)] == pytest.approx(before)
    d.arrival(0, capture_s=tick * TICK, arrival_s=tick * TICK + 0.025)
    assert _until(d, tick)[2] == pytest.approx(0.025 + before[2])


def test_the_floor_holds_a_deadline_up() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT, margin_s=0.0, floor_s=0.002)
    _feed(d, [{0: 0.001, 1: 0.0011}] * 50)
    assert d.offset_s(1) == pytest.approx(0.002)


def test_the_deadline_is_capped_at_wait_s_after_the_opening() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    tick = _feed(d, [{0: 0.001, 2: 0.031 + 0.001 * (i % 30)} for i in range(200)])  # to 60 ms
    assert d.offset_s(2) == WAIT
    d.arrival(0, capture_s=tick * TICK, arrival_s=tick * TICK + 0.02)
    assert _until(d, tick)[2] == pytest.approx(WAIT)
    fixed = LinkDeadlines(tick_s=TICK, wait_s=WAIT, adaptive=False)
    tick = _feed(fixed, [{0: 0.001, 1: 0.001}] * 200)
    assert _until(fixed, tick) == pytest.approx([WAIT] * 3)  # the fixed window, none silent


def test_a_link_whose_delays_grow_gets_a_longer_deadline_back() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    tick = _feed(d, [{0: 0.001, 1: 0.002}] * 200)
    short = d.offset_s(1)
    assert short == pytest.approx(0.003)
    # corner 1 now takes 20 ms more: each of its scans comes after its tick was decided
    for _ in range(3):
        open_s = tick * TICK
        d.arrival(0, capture_s=open_s, arrival_s=open_s + 0.001)
        d.decided(tick)
        assert d.arrival(1, capture_s=open_s, arrival_s=open_s + 0.021) is True  # late
        tick += 1
    assert d.late[1] == 3
    assert d.offset_s(1) == pytest.approx(0.022)  # the third slow scan lifted the quantile
    # and it shortens again once the slow ones have left the window
    _feed(d, [{0: 0.001, 1: 0.002}] * 200, first_tick=tick)
    assert d.offset_s(1) == pytest.approx(short)


def test_only_scans_after_the_decision_and_within_wait_s_are_late() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    _feed(d, [{1: 0.001, 2: 0.002}] * 50, first_tick=10)  # ticks 10..59 decided
    open_s = 60 * TICK
    assert d.arrival(1, capture_s=open_s, arrival_s=open_s + 0.004) is False  # before: used
    d.decided(60)
    assert d.arrival(2, capture_s=open_s, arrival_s=open_s + 0.01) is True  # after, in wait_s
    assert d.arrival(0, capture_s=open_s, arrival_s=open_s + 0.07) is False  # past wait_s
    assert d.observations(2) == 51 and d.observations(0) == 1  # both enter the window
    # a second scan of the tick from one lidar is no delay and no late scan
    assert d.arrival(2, capture_s=open_s, arrival_s=open_s + 0.02) is None
    d.decided(61)
    # a scan of an older tick is not the current tick's: ignored
    assert d.arrival(1, capture_s=open_s, arrival_s=open_s + 0.11) is None
    assert d.observations(2) == 51 and d.observations(1) == 51 and d.late == [0, 0, 1]


def test_a_silent_lidar_is_not_waited_for_until_it_sends_again() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT, silent_ticks=10)
    tick = _feed(d, [{0: 0.001, 1: 0.002, 2: 0.002}] * 50)
    tick = _feed(d, [{0: 0.001, 1: 0.002}] * 9, first_tick=tick)  # corner 2 goes quiet
    assert not d.silent(2, tick)  # nine ticks without it: still waited for
    assert _until(d, tick)[2] == pytest.approx(WAIT)  # no scan of this tick yet
    tick = _feed(d, [{0: 0.001, 1: 0.002}], first_tick=tick)
    assert d.silent(2, tick) and not d.silent(1, tick)
    assert _until(d, tick)[2] == pytest.approx(0.0)  # the opening: never waited for
    open_s = tick * TICK
    d.arrival(0, capture_s=open_s, arrival_s=open_s + 0.001)
    d.arrival(1, capture_s=open_s, arrival_s=open_s + 0.002)
    d.decided(tick)
    assert d.arrival(2, capture_s=open_s, arrival_s=open_s + 0.003) is True  # back: late
    assert not d.silent(2, tick + 1)
    never = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    assert never.silent(0, 5) and _until(never, 5) == pytest.approx([0.0] * 3)


def test_the_tick_of_a_scan_is_its_capture_stamps_nearest_grid_point() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT)
    assert d.tick_of(12.3004) == 123 and d.tick_of(12.2996) == 123 and d.tick_of(12.36) == 124


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"deadline": "learned"}, "robot.deadline"),
        ({"deadline_quantile": 1.5}, "robot.deadline_quantile"),
        ({"deadline_quantile": 0.3}, "robot.deadline_quantile"),
        ({"deadline_margin_s": -0.001}, "robot.deadline_margin_s"),
        ({"deadline_floor_s": -1}, "robot.deadline_floor_s"),
        ({"deadline_window": 3}, "robot.deadline_window"),
        ({"deadline_silent_ticks": 0}, "robot.deadline_silent_ticks"),
    ],
)
def test_bad_deadline_settings_fail_naming_the_field(values: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        build_config(values)


def test_the_settings_reach_the_deadlines() -> None:
    from fusionrl.robot.policy_node import link_deadlines

    cfg = build_config({})
    assert cfg.deadline == "adaptive"
    d = link_deadlines(build_config({"deadline_quantile": 0.9, "deadline_margin_s": 0.004}))
    assert (d.adaptive, d.quantile, d.margin_s, d.wait_s) == (True, 0.9, 0.004, cfg.wait_s)
    assert link_deadlines(build_config({"deadline_silent_ticks": 30})).silent_ticks == 30
    assert not link_deadlines(build_config({"deadline": "fixed"})).adaptive


def _run_loop(config: Any, lost: Any, ticks: int) -> tuple[list[float], dict[str, Any]]:
    """The real-time loop for ``ticks`` ticks on the wall clock, the robot lidar and corner 1
    arriving 1 ms after each tick opens, corner 2 too except on ticks where ``lost(n)``;
    returns each decision's time after its tick opened and the policy's stats record."""
    from fusionrl.robot.policy_node import _Inbox, _realtime_loop, _Stats, link_deadlines
    from fusionrl.robot.scan import Scan

    inbox = _Inbox(config.max_age_s, deadlines=link_deadlines(config))
    stats, stop = _Stats(), threading.Event()
    decided: dict[int, float] = {}

    def decide(tick: int, fused: Any) -> None:
        decided[tick] = time.time() - tick * config.tick_s
        stats.add(fused, 0.0)

    loop = threading.Thread(
        target=_realtime_loop,
        args=(
            config,
            inbox,
            stats,
            decide,
            stop,
            SimpleNamespace(due=lambda _: False),
            SimpleNamespace(kind="onnx"),
        ),
    )
    loop.start()
    try:
        k = int(time.time() / config.tick_s) + 2
        for n in range(ticks):
            open_s = (k + n) * config.tick_s
            time.sleep(max(0.0, open_s + 0.001 - time.time()))
            for sensor in (0, 1, 2):
                if sensor == 2 and lost(n):
                    continue
                inbox._accept(Scan(sensor, n, 1, open_s, np.ones(128, np.float32)))
        time.sleep(config.tick_s)
    finally:
        stop.set()
        loop.join(5)
    with inbox.cond:
        record = stats.record(inbox, "onnx")
    waits = [decided[k + n] for n in range(ticks) if k + n in decided and lost(n)]
    return waits, record


def test_the_realtime_loop_waits_for_a_lost_scan_only_as_long_as_its_link_needs() -> None:
    """After warm-up a tick that loses corner 2's scan is decided at corner 2's learned
    deadline, far sooner than the fixed window of 90 ms; the stats say so."""
    config = build_config({"wait_s": 0.09})

    def lost(n: int) -> bool:
        return n >= 12 and n % 2 == 0

    waits, record = _run_loop(config, lost, ticks=22)
    assert len(waits) >= 4
    # a few ms of learned deadline; the margin is for a loaded machine's wake-ups
    assert float(np.median(waits)) < 0.045, waits
    assert record["policy/deadline_ms[corner2]"] < 45
    assert record["policy/deadline_ms[robot]"] < 45
    assert set(record) >= {f"policy/late_scans[{s}]" for s in ("robot", "corner1", "corner2")}
    # corner 2 lost every other tick of the last ten: its loss learned, its level lowered
    assert 0.2 <= record["policy/link_loss[corner2]"] <= 0.5
    assert record["policy/link_loss[robot]"] == 0.0
    assert record["policy/deadline_level[robot]"] == 0.99
    assert record["policy/deadline_level[corner2]"] < 0.99


def _lossy(d: LinkDeadlines, *, loss: float, ticks: int, seed: int = 0) -> None:
    """Corner 1 a lossy link with a long tail of delays (1-2 ms, one scan in ten 6-10 ms late
    after the robot's), the robot's wired and never lost."""
    rng = np.random.default_rng(seed)
    plan = []
    for _ in range(ticks):
        arrivals = {0: 0.002}
        if rng.random() >= loss:
            slow = rng.random() < 0.1
            arrivals[1] = 0.002 + (rng.uniform(0.006, 0.010) if slow else rng.uniform(0.001, 0.002))
        plan.append(arrivals)
    _feed(d, plan)


def test_the_loss_of_each_link_is_learned_from_the_ticks_its_scan_missed() -> None:
    d = LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=0.1)
    _lossy(d, loss=0.3, ticks=600)
    assert d.loss(0) == 0.0
    assert d.loss(1) == pytest.approx(0.3, abs=0.08)
    assert d.loss(2) == 1.0 and d.level(2) == 0.0  # never sent (and silent: not waited for)


def test_worth_waits_less_for_a_lossy_link_and_as_long_for_a_lossless_one() -> None:
    plain = LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=0.0)
    worth = LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=0.2)
    for d in (plain, worth):
        _lossy(d, loss=0.3, ticks=600)
    # at q0.99 the slow tenth is waited for; at 30% loss a missing scan that late is
    # mostly a lost one: P(comes | missing) < 0.2 beyond the 0.89 quantile, inside the fast
    assert plain.offset_s(1) > 0.006 + plain.margin_s
    assert worth.level(1) == pytest.approx(1 - 0.2 * worth.loss(1) / (0.8 * (1 - worth.loss(1))))
    assert worth.offset_s(1) < 0.0035 + worth.margin_s
    assert worth.level(0) == plain.level(0) == plain.quantile  # the wired lidar: never lost
    lossless = LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=0.2)
    _lossy(lossless, loss=0.0, ticks=600)
    assert lossless.level(1) == lossless.quantile
    assert lossless.offset_s(1) > 0.006 + lossless.margin_s


def test_bad_worth_fails() -> None:
    with pytest.raises(ValueError, match="worth"):
        LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=1.0)
