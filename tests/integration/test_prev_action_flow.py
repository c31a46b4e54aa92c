"""The previous action end to end over real processes: a `fusion actor` whose settings name
late-acc-prev (the variant that reads the previous action) acts with such a network's weights in
the real arena and publishes to a real `fusion replay` over a real router on loopback.

- Every experience message carries the column (FLAG_PREV_ACTION); within each episode the
  previous action of s is the action of the step before (none at the episode's first step) and
  that of s' is the transition's own action (one-step transitions here).
- Samples from the replay carry it too, with the same rows.
- The actor acted with the previous actions it recorded: its actions at epsilon 0 are the
  network's greedy choice given them.
"""

from __future__ import annotations

import subprocess
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from conftest import child_env, free_port, fusion_argv, start_logged, stop_process, wait_port

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.spec import PREV_NONE
from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, decode
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights
from fusionrl.models.policy import q_values
from fusionrl.replay.client import BatchFetcher

pytestmark = pytest.mark.integration

RUN = "itest-prev-action"
ENVS, STEPS = 8, 8 * 60

CONFIG = f"""
[arena]
max_episode_steps = 25

[learner]
architecture = "late-acc-prev"

[replay]
capacity = 5000
min_size_to_sample = 200
stats_period_s = 0.5

[actor]
n_step = 1
num_envs = {ENVS}
max_env_steps = {STEPS}
publish_batch = 64
stats_period_s = 0.5
epsilon_start = 0.0
epsilon_end = 0.0
replay_wait_s = 30.0
"""


@pytest.fixture(scope="module")
def flow(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Transitions, Transitions]]:
    """(every experience message, concatenated; a sample from the replay)."""
    tmp = tmp_path_factory.mktemp("prev-action")
    weights = tmp / "policy.safetensors"
    model_weights.save(
        weights,
        make_q_network("late-acc-prev", seed=4),
        architecture="late-acc-prev",
        version=3,
        learner_step=100,
    )
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--run", RUN, "--connect", endpoint]
    got: list[Transitions] = []
    lock = threading.Lock()

    def on_experience(sample: Any) -> None:
        _, t = decode(bytes(sample.payload.to_bytes()), expect_kind=KIND_EXPERIENCE)
        with lock:
            got.append(t)

    procs: list[subprocess.Popen[bytes]] = []
    router = subprocess.Popen(
        fusion_argv("router", "--listen", endpoint), env=child_env(), stderr=subprocess.DEVNULL
    )
    log = tmp / "processes.log"
    try:
        wait_port(port)
        replay_cfg = tmp / "replay.toml"
        replay_cfg.write_text(CONFIG)
        actor_cfg = tmp / "actor.toml"
        actor_cfg.write_text(CONFIG + f'weights_path = "{weights}"\n')
        with open_session(ZenohConfig(run=RUN, connect=(endpoint,))) as session:
            keys = Keys(RUN)
            sub = session.declare_subscriber(keys.experience_all, on_experience)
            procs.append(start_logged(["replay", *common, "--config", str(replay_cfg)], log))
            actor = start_logged(
                ["actor", *common, "--config", str(actor_cfg), "--index", "0"], log
            )
            procs.append(actor)
            assert actor.wait(180) == 0, log.read_text()[-3000:]
            with BatchFetcher(session, keys, batch_size=256, batches_per_fetch=1, prefetch=1) as f:
                sample = f.sample(timeout_s=30.0)
            sub.undeclare()
        with lock:
            experience = Transitions.concat(got)
        assert len(experience) == STEPS, f"captured {len(experience)} of {STEPS} transitions"
        yield experience, sample
    finally:
        for proc in procs:
            stop_process(proc, 20.0)
        stop_process(router)


@pytest.mark.timeout(300)
def test_each_transition_carries_the_action_before_s_and_before_s(
    flow: tuple[Transitions, Transitions],
) -> None:
    t, _ = flow
    assert t.prev_action is not None
    np.testing.assert_array_equal(t.prev_action[:, 1], t.action)  # one-step: s' after a
    starts = 0
    for eid in np.unique(t.episode_id):
        rows = np.flatnonzero(t.episode_id == eid)
        rows = rows[np.argsort(t.episode_step[rows])]
        steps = t.episode_step[rows].astype(int)
        if steps[0] == 0:
            starts += 1
            assert t.prev_action[rows[0], 0] == PREV_NONE
        consecutive = np.flatnonzero(np.diff(steps) == 1)
        np.testing.assert_array_equal(
            t.prev_action[rows[consecutive + 1], 0], t.action[rows[consecutive]]
        )
    assert starts >= ENVS  # every arena's first episode, at least


@pytest.mark.timeout(300)
def test_the_replays_samples_carry_the_column(flow: tuple[Transitions, Transitions]) -> None:
    t, sample = flow
    assert sample.prev_action is not None and t.prev_action is not None
    key = {
        (int(e), int(s)): tuple(p)
        for e, s, p in zip(t.episode_id, t.episode_step, t.prev_action.tolist(), strict=True)
    }
    for e, s, p in zip(
        sample.episode_id, sample.episode_step, sample.prev_action.tolist(), strict=True
    ):
        assert key[(int(e), int(s))] == tuple(p)


@pytest.mark.timeout(300)
def test_the_actor_acted_on_the_previous_actions_it_recorded(
    flow: tuple[Transitions, Transitions],
) -> None:
    t, _ = flow
    assert t.prev_action is not None
    net = make_q_network("late-acc-prev", seed=4).eval()
    scans = t.scans_mm.astype(np.float32) / 1000.0
    q = q_values(net, scans, t.present, prev_action=t.prev_action[:, 0])
    # epsilon 0 and no guidance: the network's greedy choice (the scans travel as whole mm)
    agree = float((q.argmax(1) == t.action).mean())
    assert agree > 0.95, agree
