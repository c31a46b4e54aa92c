"""Every refused sample query is counted under its reason in ``replay/refused_queries``
(docs/replay.md, Wire usage): ``bad_parameters`` and ``busy`` as well as the gate's
``not_ready``. The service's own query functions run against stand-in queries, no zenoh."""

from __future__ import annotations

import queue
import threading
from typing import Any

from fusionrl.core.config import ReplayConfig
from fusionrl.core.keys import Keys
from fusionrl.replay.service import _accept_query, _sample_worker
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
