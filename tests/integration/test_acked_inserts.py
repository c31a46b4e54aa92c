"""Acknowledged inserts (docs/replay.md, "Acknowledged inserts"), with real processes over a
`fusion router` on loopback: a publisher process streams through the real ``Inserter`` while the
replay is SIGKILLed twice, once with everything acknowledged (the restored pool is exactly the
acknowledged count) and once mid-stream (every acknowledged transition comes back, the rest is
resent, and the pool ends equal to what was sent, each transition once). And the inserter's own
bound: with nobody acknowledging, it resends, gives up the oldest when its buffer overflows, and
counts every message so lost.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from conftest import child_env, wait_for
from conftest import replay_process as _replay_process

from fusionrl.core.config import ReplayConfig, ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import ACK_LOGGED, KIND_EXPERIENCE, Acks, Transitions, decode, encode_ack
from fusionrl.replay.client import InfoTimeout, Inserter, info
from fusionrl.replay.log import IngestLog
from fusionrl.replay.snapshot import restore_latest
from fusionrl.replay.table import Table

pytestmark = pytest.mark.integration

RUN = "itest-acks"
KEYS = Keys(RUN)
PER_MESSAGE = 64

# A publisher process: ``first`` messages, then (once the file ``go`` exists) ``second`` more;
# its Inserter's stats go to ``stats`` every 20 ms, from a thread (insert blocks while no replay
# listens). Exits 0 only when flush() saw every message acknowledged.
PUBLISHER = """
import json, os, sys, threading, time, numpy as np
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import Transitions
from fusionrl.replay.client import Inserter
endpoint, actor, first, second, go, stats = sys.argv[1:7]
first, second = int(first), int(second)
def write(ins):
    tmp = stats + ".tmp"
    with open(tmp, "w") as f:
        json.dump(ins.stats(), f)
    os.replace(tmp, stats)
with open_session(ZenohConfig(run="itest-acks", connect=(endpoint,))) as s:
    ins = Inserter(s, Keys("itest-acks"), actor_id=actor, put_timeout_s=120.0, ack_timeout_s=2.0)
    done = threading.Event()
    def report():
        while not done.wait(0.02):
            write(ins)
    threading.Thread(target=report, daemon=True).start()
    for m in range(first + second):
        if m == first:
            while not os.path.exists(go):
                time.sleep(0.02)
        t = Transitions.empty(64)
        t.episode_id[:] = m
        t.episode_step[:] = np.arange(64)
        t.scans_mm[:] = ((m * 64 + np.arange(64)) % 5600)[:, None, None]
        t.reward[:] = -0.25
        ins.insert(t)
    ok = ins.flush(120.0)
    done.set()
    write(ins)
    ins.close()
    sys.exit(0 if ok else 3)
"""


def try_info(session: zenoh.Session) -> dict[str, Any] | None:
    try:
        return info(session, KEYS, timeout_s=1.0)
    except InfoTimeout:
        return None


def read_stats(path: Path) -> dict[str, int] | None:
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError):
        return None


replay_process = functools.partial(_replay_process, run=RUN)


def test_kill9_of_the_replay_loses_no_acknowledged_transition(
    router_endpoint: str, tmp_path: Path
) -> None:
    snap = tmp_path / "snapshots"
    # No snapshot within the test: what was accepted comes back from the log alone.
    args = ("--capacity", "50000", "--min-size", "100", "--snapshot-dir", str(snap))
    args += ("--snapshot-period-s", "3600")
    first, second = 20, 200
    go, stats = tmp_path / "go", tmp_path / "stats.json"
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
        with replay_process(router_endpoint, *args) as proc:
            wait_for(lambda: try_info(session), 60, "the replay")
            pub = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    PUBLISHER,
                    router_endpoint,
                    "a0",
                    str(first),
                    str(second),
                    str(go),
                    str(stats),
                ],
                env=child_env(),
            )
            # 1. Everything put so far is acknowledged; SIGKILL; the restored pool is exactly
            # the acknowledged count.
            quiet = wait_for(
                lambda: (s := read_stats(stats)) and s["acked_messages"] == first and s,
                60,
                f"{first} acknowledged messages",
            )
            assert quiet["unacked_messages"] == 0 and quiet["resent_messages"] == 0
            os.kill(proc.pid, 9)
            proc.wait(10)
        with replay_process(router_endpoint, *args) as proc:
            rec = wait_for(lambda: try_info(session), 60, "the restarted replay")
            assert rec["replay/size"] == PER_MESSAGE * rec["replay/log_replayed_messages"]
            assert rec["replay/size"] == quiet["acked_transitions"] == first * PER_MESSAGE
            # 2. SIGKILL in the middle of the stream.
            go.touch()
            wait_for(
                lambda: (
                    (r := try_info(session))
                    and r["replay/inserted_transitions"] >= (first + 30) * PER_MESSAGE
                ),
                60,
                "a stream under way",
            )
            os.kill(proc.pid, 9)
            proc.wait(10)
            time.sleep(0.5)  # acks the dead replay had already put arrive by now
            at_kill = read_stats(stats)
            assert at_kill is not None
            time.sleep(0.5)
            assert read_stats(stats)["acked_messages"] == at_kill["acked_messages"]  # type: ignore[index]
        with replay_process(router_endpoint, *args):
            rec = wait_for(lambda: try_info(session), 60, "the replay, restarted again")
            restored = PER_MESSAGE * rec["replay/log_replayed_messages"]
            # Every acknowledged transition came back; beyond them at most what was logged but
            # not yet acknowledged when the kill came (one drain round, the ingest queue's 32).
            assert at_kill["acked_transitions"] <= restored
            assert restored - at_kill["acked_transitions"] <= 32 * PER_MESSAGE
            # In flight at the kill, never acknowledged: the inserter resends it now.
            assert at_kill["unacked_messages"] >= 1
            assert pub.wait(120) == 0  # flush() saw every message acknowledged
            final = read_stats(stats)
            assert final is not None
            total = (first + second) * PER_MESSAGE
            rec = wait_for(
                lambda: (r := try_info(session)) and r["replay/size"] == total and r,
                20,
                "every transition",
            )
            assert final["acked_transitions"] == total == rec["replay/inserted_transitions"]
            assert final["resent_messages"] >= at_kill["unacked_messages"]
            assert final["refused_messages"] == final["unacked_messages"] == 0
            assert final["abandoned_unacked_messages"] == 0
            # Resends of what the log already held are duplicates, acknowledged as held (the
            # actor counts a held ack only if the first ack had not come).
            rejects = rec["replay/rejects"]
            assert set(rejects) <= {"duplicate"}
            assert rejects.get("duplicate", 0) == rec["replay/acked_messages"]["held"]
            assert final["acked_held_messages"] <= rec["replay/acked_messages"]["held"]
            assert rec["replay/ack_messages_sent"] >= 1
            assert rec["replay/lost_batches"] == {"a0": 0}  # the gaps were filled late
    # The files alone (the final snapshot, and the log after it): every message sent, once.
    table = Table(ReplayConfig(capacity=50000, min_size_to_sample=100, snapshot_dir=str(snap)))
    path, meta, _ = restore_latest(snap, table.storage)
    if path is not None:
        table.restored(meta["extra"])
    for payload in IngestLog(snap, fsync_period_s=1.0).recover(since_tail=table.storage.tail):
        table.insert(*decode(payload, expect_kind=KIND_EXPERIENCE))
    got = table.storage.gather(np.arange(table.storage.size))
    pairs = list(zip(got.episode_id.tolist(), got.episode_step.tolist(), strict=True))
    assert len(pairs) == len(set(pairs)) == total
    assert set(got.episode_id.tolist()) == set(range(first + second))


def test_without_acks_the_inserter_resends_waits_and_counts_what_it_abandons(
    router_endpoint: str,
) -> None:
    seen: list[int] = []
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
        # a stand-in replay that stores nothing and acknowledges nothing
        sub = session.declare_subscriber(
            KEYS.experience_all, lambda s: seen.append(decode(s.payload.to_bytes())[0].seq)
        )
        ins = Inserter(session, KEYS, actor_id="mute", unacked_messages=4, ack_timeout_s=0.3)
        try:
            for _ in range(10):
                ins.insert(Transitions.empty(8))
            wait_for(lambda: ins.stats()["resent_messages"] >= 4, 10, "resends")
            s = ins.stats()
            # a window of 4: the other 6 wait in the queue (the thread holds one), none is lost
            assert (s["published_messages"], s["unacked_messages"], s["acked_messages"]) == (
                4,
                4,
                0,
            )
            assert s["waits_for_acks"] == 1 and s["queue_messages"] == 5
            assert not ins.flush(0.2)  # unacknowledged: not flushed
            # 0..3 went out again (the subscriber may see a put after the Inserter counts it)
            wait_for(lambda: len(seen) > 4, 10, "resends reach the subscriber")
            assert set(seen) == set(range(4))
            # A replay's ack of two of them frees two places; one for another epoch is ignored.
            pub = session.declare_publisher(KEYS.replay_ack("mute"))
            acks = Acks(np.array([0, 1], np.uint64), np.array([ACK_LOGGED] * 2, np.uint8))
            pub.put(encode_ack(acks, sender="replay", seq=0, epoch=ins.epoch ^ 1))
            pub.put(encode_ack(acks, sender="replay", seq=1, epoch=ins.epoch))
            pub.put(b"not an ack")
            s = wait_for(
                lambda: (
                    (st := ins.stats())["published_messages"] == 6
                    and st["stray_acks"] + st["bad_acks"] == 2
                    and st
                ),
                10,
                "two more puts and both strays counted",
            )
            assert (s["stray_acks"], s["bad_acks"], s["acked_messages"]) == (1, 1, 2)
            assert (s["acked_transitions"], s["unacked_messages"]) == (16, 4)
            wait_for(lambda: {4, 5} <= set(seen), 10, "the two new puts reach the subscriber")
            assert set(seen) == set(range(6))
            pub.undeclare()
        finally:
            ins.close(timeout_s=0.5)
            sub.undeclare()
    # 2..5 put and never acknowledged, 6..9 never put: all counted at close
    assert ins.stats()["abandoned_unacked_messages"] == 8
