"""Prioritized replay over real zenoh: a `fusion replay` process behind a `fusion router` on
loopback TCP (multicast scouting off, an explicit free port: tests/conftest.py).

One test samples, sends new priorities on ``replay/priorities`` as the learner does, and sees
the next samples follow them; a malformed priorities message is rejected and counted while
the replay keeps serving. Another runs a real `fusion learner` against a prioritized replay
and finds its priorities applied there.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from conftest import child_env, fusion_argv, stop_process, wait_for

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import Transitions
from fusionrl.replay.client import BatchFetcher, InfoTimeout, Inserter, PrioritySender, info

pytestmark = pytest.mark.integration

RUN = "itest-per"
KEYS = Keys(RUN)
N = 200
HOT = np.arange(10)  # the transitions given a large |TD|


def try_info(session: zenoh.Session) -> dict[str, Any] | None:
    try:
        return info(session, KEYS, timeout_s=1.0)
    except InfoTimeout:
        return None


def test_samples_follow_the_priorities_the_learner_sends(router_endpoint: str) -> None:
    env = {**child_env(), "FUSION_REPLAY__SAMPLING": "prioritized"}
    cmd = fusion_argv(
        "replay",
        "--run",
        RUN,
        "--connect",
        router_endpoint,
        "--capacity",
        "1000",
        "--min-size",
        "100",
    )
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
            wait_for(lambda: try_info(session), 30, "the replay to answer replay/info")
            # N one-step episodes whose episode id is their insert index
            t = Transitions.empty(N)
            t.episode_id[:] = np.arange(N)
            t.terminated[:] = True
            with Inserter(session, KEYS, actor_id="actor-0") as inserter:
                inserter.insert(t)
                assert inserter.flush(20.0)
            wait_for(lambda: (r := try_info(session)) and r["replay/size"] == N, 30, "the inserts")

            # 1. Every transition starts at the max priority: weights 1, the index names it.
            with BatchFetcher(session, KEYS, batch_size=32, batches_per_fetch=4, prefetch=1) as s:
                b = s.sample(timeout_s=10)
            assert b.sample_index is not None and b.sample_weight is not None
            np.testing.assert_array_equal(b.sample_index, b.episode_id)
            np.testing.assert_array_equal(b.sample_weight, 1.0)

            # 2. New priorities, as the learner sends them; plus a stale index and garbage.
            td = np.where(np.isin(np.arange(N), HOT), 100.0, 0.0).astype(np.float32)
            index = np.arange(N + 1, dtype=np.uint64)
            td = np.append(td, np.float32(1.0))  # index N was never stored: stale
            sender = PrioritySender(session, KEYS, sender="learner")
            raw = session.declare_publisher(KEYS.replay_priorities)
            try:

                def applied() -> dict[str, Any] | None:
                    # a fresh publisher may not yet know the replay's subscription (DROP):
                    # send again until the replay has counted one
                    if (r := try_info(session)) and r["replay/priority_messages"] >= 1:
                        return r
                    sender.send(index, td, learner_step=500, total_updates=1000)
                    return None

                wait_for(applied, 30, "a priorities message to arrive")
                raw.put(b"X" * 64)  # not a message: bad magic
                rec = wait_for(
                    lambda: (r := try_info(session)) and r["replay/rejects"] and r,
                    30,
                    "the malformed message to be counted",
                )
            finally:
                raw.undeclare()
                sender.close()
            assert rec["replay/rejects"] == {"priorities_bad_magic": 1}
            messages = rec["replay/priority_messages"]
            assert rec["replay/priority_updates_applied"] == N * messages
            assert rec["replay/priority_updates_stale"] == messages
            assert rec["replay/priority_beta"] == pytest.approx(0.7)  # 0.4 + 0.6 x 500/1000
            assert rec["replay/sampling"] == "prioritized"

            # 3. The next samples follow them: (100 + eps)^0.6 against eps^0.6.
            with BatchFetcher(session, KEYS, batch_size=32, batches_per_fetch=4, prefetch=1) as s:
                drawn = np.concatenate([s.sample(timeout_s=10).sample_index for _ in range(8)])
            assert np.isin(drawn, HOT).mean() > 0.95
            assert set(drawn.tolist()) <= set(range(N))
    finally:
        stop_process(proc, 20.0)


LEARNER_CONFIG = """
[replay]
capacity = 4096
min_size_to_sample = 256
sampling = "prioritized"
stats_period_s = 0.5

[learner]
threads = 1
total_updates = 40
priority_period_updates = 4
publish_period_updates = 1000
stats_period_s = 0.5
"""


@pytest.mark.timeout(240)
def test_a_learner_trains_with_the_weights_and_sends_priorities_back(
    router_endpoint: str, tmp_path: Path
) -> None:
    config = tmp_path / "config.toml"
    config.write_text(LEARNER_CONFIG)
    replay = subprocess.Popen(
        fusion_argv("replay", "--run", RUN, "--connect", router_endpoint, "--config", str(config)),
        env=child_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
            wait_for(lambda: try_info(session), 30, "the replay")
            rng = np.random.default_rng(0)
            t = Transitions.empty(512)
            t.scans_mm[:] = rng.integers(100, 5000, t.scans_mm.shape)
            t.next_scans_mm[:] = rng.integers(100, 5000, t.next_scans_mm.shape)
            t.present[:] = t.next_present[:] = True
            t.action[:] = rng.integers(0, 7, 512)
            t.reward[:] = -rng.random(512)
            t.episode_id[:] = np.arange(512)
            t.terminated[:] = True
            with Inserter(session, KEYS, actor_id="feeder", put_timeout_s=60.0) as inserter:
                inserter.insert(t)
                assert inserter.flush(60.0)
            wait_for(lambda: (r := try_info(session)) and r["replay/size"] == 512, 30, "inserts")
            done = subprocess.run(
                fusion_argv(
                    "learner", "--run", RUN, "--connect", router_endpoint, "--config", str(config)
                ),
                env=child_env(),
                capture_output=True,
                text=True,
                timeout=180,
            )
            assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
            # 40 updates of 32, 4 updates per message: up to 10 messages of 128 live indices
            rec = wait_for(
                lambda: (r := try_info(session)) and r["replay/priority_messages"] >= 1 and r,
                30,
                "the learner's priorities",
            )
            assert rec["replay/priority_updates_applied"] == 128 * rec["replay/priority_messages"]
            assert rec["replay/priority_updates_stale"] == 0
            assert rec["replay/rejects"] == {}
            assert rec["replay/priority_beta"] > 0.4  # the learner's step came with them
            # the |TD| of a real update: some transitions now differ from the max priority
            assert rec["replay/priority_mean"] != pytest.approx(rec["replay/priority_max"])
    finally:
        stop_process(replay, 20.0)
