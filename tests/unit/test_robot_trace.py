"""The policy node's tick trace (fusionrl.robot.trace): what it writes, what it says about where a
tick's time went, and deadline rules replayed on recorded arrivals. Pure logic, synthetic
arrivals."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from fusionrl.robot.deadline import LinkDeadlines
from fusionrl.robot.trace import (
    TRACE_SCHEMA,
    TickRecord,
    TickTrace,
    read_trace,
    replay_trace,
    summarize_ticks,
)

TICK = 0.1
WAIT = 0.05


def _trace(tmp_path: Path, plan: list[dict[int, float]], decide: list[float]) -> Path:
    """A trace of one tick per plan item, its scans at ``{sensor: delay}`` after the opening,
    decided at ``decide[i]`` after it, waited for until the decision."""
    path = tmp_path / "trace.jsonl"
    with path.open("w") as f:
        trace = TickTrace(f, tick_s=TICK, wait_s=WAIT)
        for n, (arrivals, at) in enumerate(zip(plan, decide, strict=True)):
            k = 1000 + n
            for sensor, delay in sorted(arrivals.items(), key=lambda kv: kv[1]):
                trace.arrival(sensor, tick=k, arrival_s=k * TICK + delay)
            trace.decision(k, until_s=[k * TICK + at] * 3, decided_s=k * TICK + at)
        trace.close()
    return path


def test_the_trace_keeps_every_decided_tick_with_its_late_scans(tmp_path: Path) -> None:
    buf = io.StringIO()
    trace = TickTrace(buf, tick_s=TICK, wait_s=WAIT)
    trace.arrival(0, tick=7, arrival_s=0.7 + 0.003)  # before the node's first decision
    trace.arrival(0, tick=10, arrival_s=1.0 + 0.002)
    trace.decision(10, until_s=[1.01, 1.01, 1.01], decided_s=1.0 + 0.004)
    trace.arrival(1, tick=10, arrival_s=1.0 + 0.030)  # late: after the decision
    trace.arrival(0, tick=10, arrival_s=1.0 + 0.031)  # a duplicate keeps the first
    for k in (11, 12, 13):
        trace.decision(k, until_s=[k * TICK] * 3, decided_s=k * TICK + 0.001)
    trace.arrival(2, tick=10, arrival_s=1.0 + 0.35)  # after tick 10 was written: dropped
    trace.close()
    lines = [json.loads(line) for line in buf.getvalue().splitlines()]
    assert lines[0]["schema"] == TRACE_SCHEMA and lines[0]["tick_s"] == TICK
    assert [d["tick"] for d in lines[1:]] == [10, 11, 12, 13] and trace.written == 4
    ten = TickRecord.from_json(lines[1])
    assert ten.arrivals[0] == pytest.approx(0.002) and ten.arrivals[1] == pytest.approx(0.030)
    assert ten.arrivals[2] is None and ten.decided == pytest.approx(0.004)
    assert ten.until == pytest.approx([0.01] * 3)


def test_summarize_says_which_lidar_ended_each_wait(tmp_path: Path) -> None:
    plan = [{0: 0.002, 1: 0.004, 2: 0.005}, {0: 0.002, 2: 0.003}, {0: 0.002, 1: 0.003, 2: 0.004}]
    path = _trace(tmp_path, plan, decide=[0.005, 0.009, 0.004])
    head, ticks = read_trace(path)
    assert head["tick_s"] == TICK and head["wait_s"] == WAIT and len(ticks) == 3
    s = summarize_ticks(ticks)
    assert s["ticks"] == 3
    assert s["ended_by"]["scan:corner2"]["ticks"] == 2
    assert s["ended_by"]["deadline:corner1"]["ticks"] == 1
    assert s["ended_by"]["deadline:corner1"]["max"] == pytest.approx(0.009)
    assert s["sensors"]["corner1"]["lost"] == 1 and s["sensors"]["robot"]["lost"] == 0
    assert s["wait_after_first_s"]["max"] == pytest.approx(0.007)


def test_a_bad_trace_line_is_named(tmp_path: Path) -> None:
    path = _trace(tmp_path, [{0: 0.002}], decide=[0.003])
    path.write_text(path.read_text() + '{"tick": 5, "arrivals": [1, 2]}\n')
    with pytest.raises(ValueError, match=r"trace.jsonl:3"):
        read_trace(path)
    path.write_text('{"schema": "something/else"}\n')
    with pytest.raises(ValueError, match="not a fusion.tick-trace"):
        read_trace(path)


def _lossy_ticks(n: int, *, loss: float, seed: int = 0) -> list[TickRecord]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        base = 0.002 + rng.exponential(0.0005)
        arrivals: list[float | None] = [base, None, None]
        for i in (1, 2):
            if rng.random() >= loss:
                arrivals[i] = (
                    base
                    + 0.001
                    + (rng.uniform(0.005, 0.01) if rng.random() < 0.05 else rng.exponential(0.0005))
                )
        out.append(TickRecord(tick=10_000 + k, arrivals=arrivals, until=[0.0] * 3, decided=0.0))
    return out


def test_replay_of_the_fixed_window_waits_it_out_whenever_a_scan_is_lost() -> None:
    ticks = _lossy_ticks(400, loss=0.3)
    out = replay_trace(
        ticks, lambda: LinkDeadlines(tick_s=TICK, wait_s=WAIT, adaptive=False), settle_ticks=0
    )
    assert len(out.decided_s) == 400 and out.late == [0, 0, 0]
    lost = [any(a is None for a in r.arrivals) for r in ticks]
    for decided, missing, rec in zip(out.decided_s, lost, ticks, strict=True):
        expected = WAIT if missing else max(a for a in rec.arrivals if a is not None)
        assert decided == pytest.approx(expected)


def test_replay_of_the_adaptive_rule_trades_late_scans_for_latency() -> None:
    ticks = _lossy_ticks(1500, loss=0.3)
    fixed = replay_trace(ticks, lambda: LinkDeadlines(tick_s=TICK, wait_s=WAIT, adaptive=False))
    q99 = replay_trace(ticks, lambda: LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=0.0))
    worth = replay_trace(ticks, lambda: LinkDeadlines(tick_s=TICK, wait_s=WAIT, worth=0.2))
    p99 = {
        n: float(np.quantile(r.decided_s, 0.99))
        for n, r in (("fixed", fixed), ("q99", q99), ("worth", worth))
    }
    assert p99["fixed"] == pytest.approx(WAIT)
    assert p99["worth"] < p99["q99"] < p99["fixed"]
    assert sum(worth.late) > sum(q99.late)  # the slow twentieth is given up on
    assert sum(worth.late) < 0.05 * 2 * 1500  # and no more than that
    assert worth.late[0] == q99.late[0]  # the wired lidar is never lost: waited for as before


def test_compare_rules_replays_the_rule_that_ran_and_its_loss_aware_levels() -> None:
    from fusionrl.robot.trace import WORTHS, compare_rules

    ticks = _lossy_ticks(600, loss=0.3)
    ran = {"adaptive": True, "quantile": 0.99, "worth": 0.2, "margin_s": 0.002}
    head = {"tick_s": TICK, "wait_s": WAIT, "settings": ran}
    rules = compare_rules(ticks, head)
    assert list(rules) == ["fixed", "q0.99, worth 0", *(f"worth {w:g}" for w in WORTHS)]
    assert rules["fixed"]["decided_s"]["p99"] == pytest.approx(WAIT)
    p99 = [rules[f"worth {w:g}"]["decided_s"]["p99"] for w in WORTHS]
    assert p99 == sorted(p99, reverse=True)  # a higher worth waits less
    assert rules["q0.99, worth 0"]["decided_s"]["p99"] >= p99[0]
