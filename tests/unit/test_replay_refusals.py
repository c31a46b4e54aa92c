"""Every refused sample query is counted under its reason in ``replay/refused_queries``
(docs/replay.md, Wire usage): ``bad_parameters`` and ``busy`` as well as the gate's
``not_ready``. The service's own query functions run against stand-in queries, no zenoh."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import pytest

from fusionrl.core.config import ReplayConfig
from fusionrl.core.keys import Keys
from fusionrl.core.wire import Transitions
from fusionrl.replay.service import REPLY_MARGIN_S, _accept_query, _sample_worker, wait_budget
from fusionrl.replay.table import Table


class FakeQuery:
    def __init__(self, **parameters: str) -> None:
        self.parameters = parameters
        self.errors: list[bytes] = []
        self.replies: list[Any] = []
        self.dropped = False

    def reply_err(self, payload: bytes) -> None:
        self.errors.append(payload)

    def reply(self, key: Any, payload: Any) -> None:
        self.replies.append(payload)

    def drop(self) -> None:
        self.dropped = True


def test_bad_parameters_busy_and_not_ready_are_all_counted() -> None:
    cfg = ReplayConfig(capacity=1000, min_size_to_sample=10, sample_wait_s=0.01)
    table = Table(cfg)
    queries: queue.Queue[Any] = queue.Queue(maxsize=4)
    asked = [
        FakeQuery(batch_size="x"),
        FakeQuery(batch_size="0"),
        FakeQuery(batch_size="32", num_batches=str(cfg.max_batches_per_query + 1)),
        FakeQuery(batch_size="4"),  # well formed, but the table is empty: not_ready
        FakeQuery(batch_size="4"),  # the queue holds 4: busy, answered at once
    ]
    for q in asked:
        _accept_query(queries, q, table)
    assert asked[3].errors == [] and asked[4].errors[0].startswith(b"busy:")
    assert asked[4].dropped
    stop = threading.Event()
    stop.set()  # the worker answers what is queued, then returns
    _sample_worker(table, cfg, Keys("t"), queries, stop)
    assert [q.errors[0].split(b":")[0] for q in asked[:4]] == [b"bad_parameters"] * 3 + [
        b"not_ready"
    ]
    assert table.counters.refused_queries == {"busy": 1, "bad_parameters": 3, "not_ready": 1}


# ---- how long a sample query may wait: never past its asker's own timeout ----------------
def test_a_query_without_a_timeout_waits_the_configured_time() -> None:
    assert wait_budget(1.0, asker_timeout_s=None, queued_s=30.0) == 1.0


def test_a_fresh_query_with_time_to_spare_waits_the_configured_time() -> None:
    assert wait_budget(1.0, asker_timeout_s=2.0, queued_s=0.1) == 1.0


def test_a_query_that_queued_waits_only_what_its_asker_still_listens() -> None:
    left = wait_budget(1.0, asker_timeout_s=2.0, queued_s=1.5)
    assert left == pytest.approx(2.0 - 1.5 - REPLY_MARGIN_S)


def test_a_query_whose_asker_gave_up_gets_no_draw() -> None:
    assert wait_budget(1.0, asker_timeout_s=2.0, queued_s=2.0 - REPLY_MARGIN_S) is None
    assert wait_budget(1.0, asker_timeout_s=2.0, queued_s=5.0) is None


def test_the_worker_draws_nothing_for_a_query_its_asker_gave_up_on() -> None:
    cfg = ReplayConfig(capacity=1000, min_size_to_sample=10, sample_wait_s=0.01)
    table = Table(cfg)
    table.store(Transitions.empty(100), sender="a")
    queries: queue.Queue[Any] = queue.Queue(maxsize=4)
    late = FakeQuery(batch_size="4", timeout_ms="300")
    fresh = FakeQuery(batch_size="4", timeout_ms="60000")
    _accept_query(queries, late, table)
    time.sleep(0.3)  # it waited here past its asker's timeout
    _accept_query(queries, fresh, table)
    stop = threading.Event()
    stop.set()
    _sample_worker(table, cfg, Keys("t"), queries, stop)
    assert late.errors and late.errors[0].startswith(b"expired:") and not late.replies
    assert fresh.replies and not fresh.errors
    assert table.counters.refused_queries == {"expired": 1}
    assert table.counters.sampled_transitions == 4  # the fresh query's draw, and no other
