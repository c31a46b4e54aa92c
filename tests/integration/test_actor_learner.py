"""Router + replay + learner + one actor as real processes on loopback.

Checks the issue's loop end to end: the replay fills with the actor's experience, the learner
advances, new weights reach the actor (its weights_version rises), and a learner killed with
SIGKILL and restarted resumes from its newest checkpoint's step with weights versions that keep
rising (so the actor accepts the resumed learner's weights).
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import start_logged

from fusionrl.actors.exploration import annealed_epsilon
from fusionrl.core.config import ZenohConfig
from fusionrl.core.session import open_session
from fusionrl.learner.checkpoint import list_checkpoints

pytestmark = pytest.mark.integration

RUN = "itest-al"

CONFIG = """
[replay]
capacity = 20000
min_size_to_sample = 300
stats_period_s = 0.5

[learner]
total_updates = 1000000
publish_period_updates = 20
checkpoint_period_s = 1.0
stats_period_s = 0.5

[actor]
num_envs = 8
stats_period_s = 0.5
publish_batch = 64
# Slow enough that epsilon stays off its floor (0.1) for the whole test, so the value an actor
# reports says which learner step it was computed from.
epsilon_decay_updates = 20000.0
# Leave CPU to the learner on a 2-core machine.
max_env_steps_per_s = 600.0
# Start acting (randomly) soon if the learner is still importing torch.
weights_wait_s = 2.0
"""


class StatsWatch:
    """Newest stats record per (role, id), from a subscriber on stats/**."""

    def __init__(self, session: Any) -> None:
        self._lock = threading.Lock()
        self.records: dict[tuple[str, str], dict[str, Any]] = {}
        self._sub = session.declare_subscriber(f"fusion/{RUN}/stats/**", self._on)

    def _on(self, sample: Any) -> None:
        rec = json.loads(sample.payload.to_string())
        with self._lock:
            self.records[(rec["role"], rec["id"])] = rec

    def get(self, role: str, ident: str) -> dict[str, Any]:
        with self._lock:
            return dict(self.records.get((role, ident), {}))

    def wait(self, what: str, cond: Callable[[], bool], timeout_s: float) -> None:
        t0 = time.monotonic()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cond():
                print(f"{what}: {time.monotonic() - t0:.1f} s")
                return
            time.sleep(0.1)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}: {self.records}")

    def close(self) -> None:
        self._sub.undeclare()


def _stop_all(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM to all at once (each stops cleanly), then wait; SIGKILL what hangs."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def session(router_endpoint: str) -> Iterator[Any]:
    with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as s:
        yield s


@pytest.mark.timeout(150)
def test_replay_fills_learner_advances_actor_follows_and_resume(
    router_endpoint: str, session: Any, tmp_path: Path
) -> None:
    cfg = tmp_path / "config.toml"
    cfg.write_text(CONFIG)
    ckpt_dir = tmp_path / "checkpoints"
    common = ["--run", RUN, "--connect", router_endpoint, "--config", str(cfg)]
    learner_args = ["learner", *common, "--checkpoint-dir", str(ckpt_dir)]
    watch = StatsWatch(session)
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(start_logged(["replay", *common], tmp_path / "replay.log"))
        learner = start_logged(learner_args, tmp_path / "learner.log")
        procs.append(learner)
        procs.append(start_logged(["actor", *common, "--index", "0"], tmp_path / "actor.log"))

        def replay(k: str) -> Any:
            return watch.get("replay", "replay").get(k, 0) or 0

        def learner_rec(k: str) -> Any:
            return watch.get("learner", "learner").get(k)

        def actor(k: str) -> Any:
            return watch.get("actor", "actor-0").get(k)

        watch.wait("the replay to fill", lambda: replay("replay/size") >= 300, 60)
        watch.wait("learner steps", lambda: (learner_rec("learner/learner_steps") or 0) >= 200, 60)
        first_version = actor("actor/weights_version") or 0
        watch.wait(
            "the actor's weights version to rise",
            lambda: (actor("actor/weights_version") or 0) >= max(first_version + 2, 3),
            30,
        )
        assert actor("actor/acting_randomly") is False
        assert actor("actor/env_steps") > 0 and actor("actor/episodes") > 0
        # One record: the epsilon the actor acts with is the schedule's at its weights' step.
        rec = watch.get("actor", "actor-0")
        assert rec["actor/learner_step"] > 0
        assert rec["actor/epsilon"] == pytest.approx(
            annealed_epsilon(rec["actor/learner_step"], start=1.0, end=0.1, decay_updates=20000.0),
            rel=1e-9,
        )

        # SIGKILL: no chance to checkpoint on the way out; the newest periodic one counts.
        watch.wait("a checkpoint", lambda: len(list_checkpoints(ckpt_dir)) > 0, 20)
        version_before = learner_rec("learner/weights_version")
        # the learner's own longest wait for one minibatch since its first (docs/stats.md)
        longest = learner_rec("learner/longest_batch_wait_s")
        assert longest is not None and 0.0 <= longest < 30.0, longest
        learner.kill()
        learner.wait(10)
        step = int(list_checkpoints(ckpt_dir)[-1].name.split("-")[1])
        assert step > 0
        procs.append(start_logged(learner_args, tmp_path / "learner.log"))
        watch.wait(
            "the restarted learner",
            lambda: (
                learner_rec("learner/resumed_from_step") is not None
                and learner_rec("learner/learner_steps") >= step
            ),
            60,
        )
        assert learner_rec("learner/resumed_from_step") == step
        # Versions only rise across the restart, so the actor takes the new learner's weights.
        assert learner_rec("learner/weights_version") > version_before
        watch.wait(
            "the actor to take the resumed learner's weights",
            lambda: (actor("actor/weights_version") or 0) > version_before,
            30,
        )
    finally:
        _stop_all(procs)
        watch.close()
