"""The replay service as a real process over a `fusion router` on loopback.

Several publisher processes and a sampler; malformed payloads rejected and counted while valid
traffic flows; kill -9 of the replay and a restart that restores the last snapshot.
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
from conftest import child_env, fusion_argv, wait_for
from conftest import replay_process as _replay_process

from fusionrl.core.config import ReplayConfig, ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, decode, encode
from fusionrl.replay.client import BackPressureTimeout, BatchFetcher, InfoTimeout, Inserter, info
from fusionrl.replay.log import IngestLog
from fusionrl.replay.snapshot import complete_snapshots, restore_latest
from fusionrl.replay.table import Table

pytestmark = pytest.mark.integration

RUN = "itest-replay"
KEYS = Keys(RUN)

# A publisher process: K=4 arenas, episodes of 10 steps, observations a function of
# (episode id, step) so a sampled transition can be checked end to end.
PUBLISHER = """
import sys, numpy as np
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import Transitions
from fusionrl.replay.client import Inserter
endpoint, actor, messages, base = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
def fill(eid, step):
    return (eid * 37 + step * 11) % 5600
with open_session(ZenohConfig(run="itest-replay", connect=(endpoint,))) as s:
    ins = Inserter(s, Keys("itest-replay"), actor_id=actor, put_timeout_s=60.0)
    for m in range(messages):
        t = Transitions.empty(64)
        i = np.arange(64)
        step_global = m * 16 + i // 4
        t.episode_id[:] = base + (i % 4) * 1000 + step_global // 10
        t.episode_step[:] = step_global % 10
        t.truncated[:] = t.episode_step == 9
        t.scans_mm[:] = fill(t.episode_id, t.episode_step.astype(np.int64))[:, None, None]
        t.next_scans_mm[:] = fill(t.episode_id, t.episode_step.astype(np.int64) + 1)[:, None, None]
        t.present[:] = True
        t.next_present[:] = True
        t.action[:] = i % 7
        t.reward[:] = -0.5
        ins.insert(t)
    assert ins.flush(60.0)
    ins.close()
"""


def fill(eid: np.ndarray, step: np.ndarray) -> np.ndarray:
    return (eid.astype(np.int64) * 37 + step.astype(np.int64) * 11) % 5600


def try_info(session: zenoh.Session) -> dict[str, Any] | None:
    try:
        return info(session, KEYS, timeout_s=1.0)
    except InfoTimeout:
        return None


replay_process = functools.partial(_replay_process, run=RUN)


def publisher(endpoint: str, actor: str, messages: int, base: int) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, endpoint, actor, str(messages), str(base)],
        env=child_env(),
    )


def test_several_publishers_and_a_sampler(router_endpoint: str) -> None:
    with (
        # capacity 200k: a link window of 10k rows, more than the whole run, so no publisher
        # that the scheduler holds back loses its episode links (exact row count below)
        replay_process(router_endpoint, "--capacity", "200000", "--min-size", "1000"),
        open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session,
    ):
        wait_for(lambda: try_info(session), 30, "the replay to answer replay/info")
        pubs = [publisher(router_endpoint, f"actor-{k}", 40, k * 1_000_000) for k in range(3)]
        for p in pubs:
            assert p.wait(120) == 0
        rec = wait_for(
            lambda: (
                (r := try_info(session)) and r["replay/inserted_transitions"] == 3 * 40 * 64 and r
            ),
            60,
            "all 7680 transitions",
        )
        assert rec["replay/size"] == 7680
        assert rec["replay/lost_batches"] == {"actor-0": 0, "actor-1": 0, "actor-2": 0}
        assert rec["replay/rejects"] == {}
        # 3 actors x 4 arenas x 64 episodes of 10 steps: 11 observation rows per 10 transitions.
        assert rec["replay/obs_rows_used"] == 7680 + 7680 // 10

        with BatchFetcher(session, KEYS, batch_size=32, batches_per_fetch=8, prefetch=2) as sampler:
            for _ in range(50):
                b = sampler.sample(timeout_s=10)
                assert len(b) == 32
                np.testing.assert_array_equal(
                    b.scans_mm[:, 0, 0], fill(b.episode_id, b.episode_step)
                )
                np.testing.assert_array_equal(
                    b.next_scans_mm[:, 2, 127], fill(b.episode_id, b.episode_step + 1)
                )
                assert b.truncated.tolist() == (b.episode_step == 9).tolist()
                assert not b.terminated.any()
        rec = info(session, KEYS)
        assert rec["replay/sampled_transitions"] >= 50 * 32


def test_sampling_below_min_size_times_out_with_the_reason(router_endpoint: str) -> None:
    with (
        replay_process(router_endpoint, "--capacity", "5000", "--min-size", "1000"),
        open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session,
    ):
        wait_for(lambda: try_info(session), 30, "the replay")
        with BatchFetcher(
            session, KEYS, batch_size=8, batches_per_fetch=1, timeout_s=3.0
        ) as sampler:
            # the replay holds a query up to sample_wait_s (1 s) before it answers not_ready; on
            # a loaded machine a fixed 3 s wait once ended before any answer had come
            wait_for(lambda: sampler.last_error, 30, "the replay's first answer")
            with pytest.raises(TimeoutError, match="not_ready: size 0 < min_size_to_sample 1000"):
                sampler.sample(timeout_s=1.0)


def test_a_query_that_waited_past_its_timeout_is_answered_expired_with_nothing_drawn(
    router_endpoint: str,
) -> None:
    # Four queries at once, each with a 1.5 s timeout, while the gate is closed: the worker
    # takes them one by one, each may wait up to sample_wait_s (1 s), so the later ones would
    # be answered after their askers gave up. Those are answered `expired`, in time, and
    # nothing is drawn for them (an unseen draw would count against the rate limiter).
    with (
        replay_process(router_endpoint, "--capacity", "5000", "--min-size", "1000"),
        open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session,
    ):
        wait_for(lambda: try_info(session), 30, "the replay")
        selector = f"{KEYS.replay_sample}?batch_size=8;num_batches=1;timeout_ms=1500"
        pending = [
            session.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=1.5)
            for _ in range(4)
        ]
        answers = []
        for replies in pending:
            got = [r for r in replies]
            assert len(got) == 1, "every asker hears exactly one answer before its timeout"
            assert got[0].ok is None
            answers.append(got[0].err.payload.to_string().split(":")[0])
        assert answers[0] == "not_ready"
        assert "expired" in answers, answers
        rec = info(session, KEYS)
        assert rec["replay/refused_queries"].get("expired") == answers.count("expired")
        assert rec["replay/sampled_transitions"] == 0


def test_a_bad_timeout_ms_is_refused_as_bad_parameters(router_endpoint: str) -> None:
    with (
        replay_process(router_endpoint, "--capacity", "5000", "--min-size", "10"),
        open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session,
    ):
        wait_for(lambda: try_info(session), 30, "the replay")
        for bad in ("0", "soon"):
            replies = list(session.get(f"{KEYS.replay_sample}?timeout_ms={bad}", timeout=5.0))
            assert len(replies) == 1 and replies[0].ok is None
            assert replies[0].err.payload.to_string().startswith("bad_parameters: ")
        assert info(session, KEYS)["replay/refused_queries"]["bad_parameters"] == 2


def test_malformed_payloads_are_rejected_and_counted(router_endpoint: str) -> None:
    with (
        replay_process(router_endpoint, "--capacity", "20000", "--min-size", "100"),
        open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session,
    ):
        wait_for(lambda: try_info(session), 30, "the replay")
        good = publisher(router_endpoint, "good", 60, 0)
        valid = Transitions.empty(4)
        bad_action = Transitions.empty(4)
        bad_action.action[:] = 9
        absurd = Transitions.empty(4)
        absurd.reward[:] = 3e38  # finite, so the schema passes; no arena pays that
        evil = session.declare_publisher(
            KEYS.experience("evil"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        evil.put(b"not a message at all, but longer than the header" * 3)
        evil.put(encode(valid, kind=KIND_EXPERIENCE, sender="evil", seq=0)[:-5])  # truncated
        evil.put(encode(bad_action, kind=KIND_EXPERIENCE, sender="evil", seq=1))
        evil.put(encode(valid, kind=KIND_EXPERIENCE, sender="somebody-else", seq=2))
        evil.put(
            encode(valid, kind=2, sender="evil", seq=3)
        )  # a sample reply on the experience key
        evil.put(encode(absurd, kind=KIND_EXPERIENCE, sender="evil", seq=4))
        # Sequence numbers a plain client can forge: 13 repeated though not the newest, and
        # 2^63, which a naive count would take for 10^19 lost batches.
        for seq in (11, 15, 13, 2**63, 13):
            evil.put(encode(valid, kind=KIND_EXPERIENCE, sender="evil", seq=seq, epoch=77))
        assert good.wait(120) == 0
        rec = wait_for(
            lambda: (
                (r := try_info(session))
                and r["replay/inserted_transitions"] == 60 * 64 + 3 * 4
                and r
            ),
            60,
            "the valid traffic",
        )
        assert rec["replay/rejects"] == {
            "bad_magic": 1,
            "bad_size": 1,
            "bad_action": 1,
            "sender_mismatch": 1,
            "bad_kind": 1,
            "bad_reward_range": 1,
            "suspect_seq": 1,
            "duplicate": 1,
        }
        assert rec["replay/lost_batches"] == {"good": 0, "evil": 2}  # 12 and 14: 13 came late
        evil.undeclare()


def test_kill9_and_restart_restores_the_last_snapshot(router_endpoint: str, tmp_path: Path) -> None:
    snap = tmp_path / "snapshots"
    args = (
        "--capacity",
        "20000",
        "--min-size",
        "100",
        "--snapshot-dir",
        str(snap),
        "--snapshot-period-s",
        "0.5",
    )
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
        with replay_process(router_endpoint, *args) as proc:
            wait_for(lambda: try_info(session), 30, "the replay")
            assert publisher(router_endpoint, "a0", 30, 0).wait(120) == 0
            wait_for(
                lambda: (snap / f"snapshot-{30 * 64:016d}" / "COMPLETE").exists(),
                20,
                "a snapshot holding all 1920 transitions",
            )
            before = info(session, KEYS)
            os.kill(proc.pid, 9)
            proc.wait(10)
        assert before["replay/size"] == 1920
        with replay_process(router_endpoint, *args):
            rec = wait_for(lambda: try_info(session), 30, "the restarted replay")
            assert rec["replay/size"] == 1920
            assert rec["replay/inserted_transitions"] == 1920
            assert rec["replay/restored_from"].endswith(f"snapshot-{1920:016d}")
            assert rec["replay/restored_transitions"] == 1920
            assert rec["replay/restore_s"] < 5.0
            with BatchFetcher(session, KEYS, batch_size=16, batches_per_fetch=2) as sampler:
                b = sampler.sample(timeout_s=10)
                np.testing.assert_array_equal(
                    b.scans_mm[:, 1, 5], fill(b.episode_id, b.episode_step)
                )
            # The same actor restarting (seq from 0 again) is seen as a restart, not as loss.
            assert publisher(router_endpoint, "a0", 5, 5_000_000).wait(120) == 0
            rec = wait_for(
                lambda: (r := try_info(session)) and r["replay/size"] == 1920 + 320 and r,
                20,
                "the new inserts",
            )
            assert rec["replay/lost_batches"] == {"a0": 0}


def published(messages: int, base: int) -> set[tuple[int, int]]:
    """The (episode_id, episode_step) pairs PUBLISHER sends: each once."""
    i = np.arange(64)
    out = set()
    for m in range(messages):
        g = m * 16 + i // 4
        out.update(zip((base + (i % 4) * 1000 + g // 10).tolist(), (g % 10).tolist(), strict=True))
    return out


def test_kill9_loses_nothing_accepted_thanks_to_the_log(
    router_endpoint: str, tmp_path: Path
) -> None:
    # No periodic snapshot in the test's time: everything after the start is in the log only.
    snap = tmp_path / "snapshots"
    args = ("--capacity", "50000", "--min-size", "100", "--snapshot-dir", str(snap))
    args += ("--snapshot-period-s", "3600")
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
        with replay_process(router_endpoint, *args) as proc:
            wait_for(lambda: try_info(session), 30, "the replay")
            assert publisher(router_endpoint, "a0", 30, 0).wait(120) == 0
            wait_for(
                lambda: (r := try_info(session)) and r["replay/inserted_transitions"] == 1920,
                30,
                "1920 transitions",
            )
            os.kill(proc.pid, 9)
            proc.wait(10)
        assert not complete_snapshots(snap)
        with replay_process(router_endpoint, *args) as proc:
            rec = wait_for(lambda: try_info(session), 30, "the restarted replay")
            assert rec["replay/restored_from"] is None  # no snapshot: all from the log
            assert rec["replay/log_replayed_messages"] == 30
            assert rec["replay/restored_transitions"] == 1920
            assert (rec["replay/size"], rec["replay/inserted_transitions"]) == (1920, 1920)
            assert rec["replay/lost_batches"] == {"a0": 0}
            pool = published(30, 0)
            with BatchFetcher(session, KEYS, batch_size=32, batches_per_fetch=16) as sampler:
                for _ in range(64):
                    b = sampler.sample(timeout_s=10)
                    got = zip(b.episode_id.tolist(), b.episode_step.tolist(), strict=True)
                    assert set(got) <= pool
                    np.testing.assert_array_equal(
                        b.scans_mm[:, 0, 0], fill(b.episode_id, b.episode_step)
                    )
            # Now kill -9 in the middle of a stream: everything the replay had accepted (at
            # least what its last answer counted) comes back from the log.
            streaming = publisher(router_endpoint, "a1", 200, 10_000_000)
            seen = wait_for(
                lambda: (
                    (r := try_info(session))
                    and r["replay/inserted_transitions"] >= 1920 + 20 * 64
                    and r
                ),
                60,
                "a stream under way",
            )
            os.kill(proc.pid, 9)
            proc.wait(10)
        with replay_process(router_endpoint, *args):
            rec = wait_for(lambda: try_info(session), 30, "the replay, restarted again")
            assert 64 * rec["replay/log_replayed_messages"] >= seen["replay/inserted_transitions"]
            assert rec["replay/lost_batches"]["a0"] == 0
            # What the publisher put while no replay listened (zenoh drops a put that matches
            # no subscriber) was never acknowledged, so its Inserter resent it: the pool ends
            # with every message once, the resends of what the log held counted as duplicates
            # (tests/integration/test_acked_inserts.py checks the counts on both sides).
            assert streaming.wait(120) == 0  # its flush() saw every message acknowledged
            rec = wait_for(
                lambda: (r := try_info(session)) and r["replay/size"] == 64 * 230 and r,
                20,
                "every message",
            )
            assert rec["replay/inserted_transitions"] == 64 * 230
            assert rec["replay/actor_restarts"] == {}
            assert set(rec["replay/rejects"]) <= {"duplicate"}
    # And the files alone rebuild that same pool: every pair stored is one that was sent, once.
    table = Table(ReplayConfig(capacity=50000, min_size_to_sample=100, snapshot_dir=str(snap)))
    path, meta, _ = restore_latest(snap, table.storage)
    if path is not None:
        table.restored(meta["extra"])
    log = IngestLog(snap, fsync_period_s=1.0)
    for payload in log.recover(since_tail=table.storage.tail):
        table.insert(*decode(payload, expect_kind=KIND_EXPERIENCE))
    s = table.storage
    got = s.gather(np.arange(s.size))
    pairs = list(zip(got.episode_id.tolist(), got.episode_step.tolist(), strict=True))
    assert s.size == rec["replay/size"] and len(set(pairs)) == len(pairs)
    assert set(pairs) == published(30, 0) | published(200, 10_000_000)
    np.testing.assert_array_equal(got.scans_mm[:, 1, 3], fill(got.episode_id, got.episode_step))


def test_inserter_pushes_back_when_nobody_listens(router_endpoint: str) -> None:
    # zenoh drops a put that no subscriber matches, so the inserter holds its messages until a
    # replay subscribes: the bounded queue fills and insert raises after put_timeout_s.
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
        ins = Inserter(session, KEYS, actor_id="lonely", queue_size=2, put_timeout_s=0.5)
        t0 = time.monotonic()
        with pytest.raises(BackPressureTimeout, match="full for 0.5 s"):
            for _ in range(10):
                ins.insert(Transitions.empty(8))
        assert time.monotonic() - t0 < 5.0
        stats = ins.stats()
        assert stats["published_messages"] == 0
        assert stats["back_pressure_timeouts"] == 1
        assert stats["waits_for_subscriber"] == 1
        assert not ins.flush(0.2)  # still held: nothing was silently dropped
        t1 = time.monotonic()
        ins.close(timeout_s=0.5)
        assert time.monotonic() - t1 < 3.0
    assert json.dumps(ins.stats())


def test_settings_that_could_deadlock_or_lose_a_snapshot_fail_at_start(tmp_path: Path) -> None:
    bad = subprocess.run(
        fusion_argv("replay", "--capacity", "10", "--min-size", "8"),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2
    assert "min_size_to_sample=8 exceeds half the capacity" in bad.stderr

    from fusionrl.replay.snapshot import write_snapshot
    from fusionrl.replay.storage import Storage

    st = Storage(100, obs_rows=105)
    st.insert(Transitions.empty(3))
    write_snapshot(st, tmp_path)
    other = subprocess.run(
        fusion_argv(
            "replay", "--capacity", "200", "--min-size", "10", "--snapshot-dir", str(tmp_path)
        ),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert other.returncode == 2
    assert "capacity=100 (table: 200)" in other.stderr


def test_sigterm_writes_a_final_snapshot_that_the_next_start_restores(
    router_endpoint: str, tmp_path: Path
) -> None:
    snap = tmp_path / "snapshots"
    args = ("--capacity", "20000", "--min-size", "100", "--snapshot-dir", str(snap))
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
        with replay_process(router_endpoint, *args) as proc:
            wait_for(lambda: try_info(session), 30, "the replay")
            assert publisher(router_endpoint, "a0", 10, 0).wait(120) == 0
            wait_for(lambda: (r := try_info(session)) and r["replay/size"] == 640, 20, "640 stored")
            assert not complete_snapshots(snap)  # the period (300 s) has not come yet
            proc.terminate()
            assert proc.wait(30) == 0
        assert [p.name for p in complete_snapshots(snap)] == [f"snapshot-{640:016d}"]
        with replay_process(router_endpoint, *args):
            rec = wait_for(lambda: try_info(session), 30, "the restarted replay")
            assert rec["replay/size"] == 640
