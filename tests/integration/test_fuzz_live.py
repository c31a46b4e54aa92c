"""A short fuzz of a live replay process over a `fusion router` on loopback: mutated
and random experience, priorities and sample-query parameters from a plain zenoh client. The
replay must keep serving, answer every query exactly once, and count every bad message under
exactly the reason its own decoders give (a local table fed the same messages in the same order
is the reference).
"""

from __future__ import annotations

import queue
import subprocess
import time
from typing import Any

import numpy as np
import pytest
import zenoh
from conftest import child_env, fusion_argv, stop_process, wait_for

from fusionrl.core.config import ReplayConfig, ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import KIND_EXPERIENCE, Priorities, Transitions, encode, encode_priorities
from fusionrl.replay.client import BatchFetcher, InfoTimeout, info
from fusionrl.replay.plausible import Plausibility
from fusionrl.replay.service import ServiceState, _apply_priorities, _ingest, _parse
from fusionrl.replay.table import Table

pytestmark = pytest.mark.integration

RUN = "itest-fuzz"
KEYS = Keys(RUN)
SEED = 13
CAPACITY, MIN_SIZE = 5000, 50


def _valid(rng: np.random.Generator, seq: int, n: int = 8) -> Transitions:
    t = Transitions.empty(n)
    t.reward[:] = -rng.random(n)
    t.action[:] = rng.integers(0, 7, n)
    t.episode_id[:] = seq
    t.episode_step[:] = np.arange(n)
    t.scans_mm[:] = rng.integers(0, 5601, t.scans_mm.shape)
    return t


def experience_messages(count: int) -> list[tuple[str, bytes]]:
    """Valid messages of actor ``v`` (so the replay fills) among mutants of every kind."""
    rng = np.random.default_rng(SEED)
    out: list[tuple[str, bytes]] = []
    for i in range(count):
        good = encode(_valid(rng, i), kind=KIND_EXPERIENCE, sender="f", seq=i, epoch=5)
        how = i % 6
        if how == 0:  # valid, from actor v
            out.append(("v", encode(_valid(rng, i), kind=KIND_EXPERIENCE, sender="v", seq=i // 6)))
            continue
        data = bytearray(good)
        if how == 1:  # bytes changed anywhere
            for pos in rng.integers(0, len(data), rng.integers(1, 6)):
                data[pos] = rng.integers(0, 256)
        elif how == 2:  # cut
            data = data[: rng.integers(0, len(data))]
        elif how == 3:  # random bytes
            data = bytearray(rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8).tobytes())
        elif how == 4:  # a header field changed (kind, flags, shape, count, sender length)
            pos = int(rng.choice([6, 7, 8, 10, 12, 32]))
            data[pos] = rng.integers(0, 256)
        out.append(("f" if how != 5 else "impostor", bytes(data)))  # 5: the wrong key
    return out


def priorities_messages(count: int) -> list[bytes]:
    rng = np.random.default_rng(SEED + 1)
    out = []
    for i in range(count):
        n = int(rng.integers(1, 20))
        td = rng.normal(size=n).astype(np.float32)
        if i % 3 == 0:
            td = np.abs(td)
        p = Priorities(rng.integers(0, 2**40, n).astype(np.uint64), td, i, int(rng.integers(0, 3)))
        data = bytearray(encode_priorities(p, sender="learner", seq=i))
        if i % 4 == 1:
            data[int(rng.integers(0, len(data)))] = int(rng.integers(0, 256))
        out.append(bytes(data[: len(data) - (i % 5 == 2)]))
    return out


def sample_selectors(count: int) -> list[str]:
    rng = np.random.default_rng(SEED + 2)
    values = ["-1", "0", "1", "8", "256", "257", "4096", "4097", "1e3", "abc", "", " 3", "0x10"]
    names = ["batch_size", "num_batches", "batch_size", "num_batches", "x", ""]
    out = []
    for _ in range(count):
        parts = [
            f"{rng.choice(names)}={rng.choice(values)}" for _ in range(int(rng.integers(0, 3)))
        ]
        out.append(";".join(parts))
    return out


class _Q:
    def __init__(self, text: str) -> None:
        self.parameters = zenoh.Parameters(text)


def try_info(session: zenoh.Session) -> dict[str, Any] | None:
    try:
        return info(session, KEYS, timeout_s=1.0)
    except InfoTimeout:
        return None


def test_a_live_replay_keeps_serving_and_counts_every_bad_message(router_endpoint: str) -> None:
    env = child_env()
    env["FUSION_REPLAY__SAMPLING"] = "prioritized"
    proc = subprocess.Popen(
        fusion_argv(
            "replay",
            "--run",
            RUN,
            "--connect",
            router_endpoint,
            "--capacity",
            str(CAPACITY),
            "--min-size",
            str(MIN_SIZE),
        ),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    cfg = ReplayConfig(capacity=CAPACITY, min_size_to_sample=MIN_SIZE, sampling="prioritized")
    mirror = Table(cfg)  # the reference: the replay's own steps, run here
    check = Plausibility(reward_min_per_step=-1.0, reward_max_per_step=0.0, max_episode_steps=100)
    mirrored = ServiceState(mirror, check)
    try:
        with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
            wait_for(lambda: try_info(session), 60, "the replay")
            experience = experience_messages(300)
            pubs = {
                who: session.declare_publisher(
                    KEYS.experience(who), congestion_control=zenoh.CongestionControl.BLOCK
                )
                for who in ("v", "f", "impostor")
            }
            wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), 10, "match")  # type: ignore[attr-defined]
            for who, payload in experience:
                pubs[who].put(payload)
                _ingest(mirrored, KEYS.experience(who), payload)
            rec = wait_for(
                lambda: (
                    (r := try_info(session))
                    and r["replay/inserted_messages"] + sum(r["replay/rejects"].values())
                    == len(experience)
                    and r
                ),
                30,
                "every experience message accounted for",
            )
            assert rec["replay/rejects"] == mirror.counters.rejects
            assert rec["replay/inserted_transitions"] == mirror.counters.inserted_transitions
            assert rec["replay/size"] == mirror.storage.size >= MIN_SIZE
            assert len(rec["replay/rejects"]) >= 5  # the mutants reached many reasons
            # Priorities: paced, so the replay's queue of 64 never drops one.
            prio = session.declare_publisher(KEYS.replay_priorities)
            updates: queue.Queue[bytes] = queue.Queue()
            pmsgs = priorities_messages(60)
            for payload in pmsgs:
                prio.put(payload)
                updates.put(payload)
                time.sleep(0.005)
            _apply_priorities(updates, mirror)
            rec = wait_for(
                lambda: (
                    (r := try_info(session))
                    and r["replay/priority_messages"]
                    + sum(v for k, v in r["replay/rejects"].items() if k.startswith("priorities_"))
                    == len(pmsgs)
                    and r
                ),
                30,
                "every priorities message accounted for",
            )
            assert rec["replay/rejects"] == mirror.counters.rejects
            assert rec["replay/priority_messages_dropped"] == 0
            assert rec["replay/priority_messages"] == mirror.counters.priority_messages
            # Sample parameters: exactly one reply per query, refusals counted by reason.
            selectors = sample_selectors(40)
            bad = 0
            for text in selectors:
                try:
                    _parse(_Q(text), cfg)  # type: ignore[arg-type]
                except ValueError:
                    bad += 1
                replies = list(session.get(f"{KEYS.replay_sample}?{text}", timeout=5.0))
                assert len(replies) == 1, text
            assert 10 <= bad <= len(selectors) - 10
            rec = info(session, KEYS)
            assert rec["replay/refused_queries"] == {"bad_parameters": bad}
            assert rec["replay/sample_queries"] == len(selectors) - bad
            # And it still serves: a valid insert is stored, a sampler gets a batch.
            for p in (*pubs.values(), prio):
                p.undeclare()
            with BatchFetcher(session, KEYS, batch_size=16, batches_per_fetch=1) as sampler:
                assert len(sampler.sample(timeout_s=10)) == 16
            assert proc.poll() is None
    finally:
        stop_process(proc, 20.0)
    assert proc.returncode == 0
