"""What real actors put into a real replay: the successors at episode ends, the flags, and the
epsilon the actor acts with.

Two `fusion actor` processes act with a fixed weights file whose metadata says learner step
``STEP`` (so their epsilon is the schedule's value at that step), in the real
:class:`fusionrl.arena.VectorArena`, and publish to a real `fusion replay` over a real router on
loopback. The test also subscribes to ``experience/**`` and keeps every message: actor-0 acts
epsilon-greedily; actor-1 is driven by the scripted controller with some random actions, so its
episodes end by a grip, a failed grip, a collision or the time limit.

- Successors (SAME_STEP autoreset): within an episode s' of step t is s of step t + 1; the s' of
  a last step is the final observation, never the first observation of the episode the arena
  reset to, and after a successful grip (the robot does not move) it equals s.
- Flags, in transitions sampled from the replay: ``terminated`` only on a successful grip,
  ``truncated`` only at the time limit, and the time limit always ends the episode.
- Epsilon: the share of actor-0's actions that are not the network's greedy choice is
  epsilon x 6/7 for the schedule's epsilon at ``STEP`` (a random action is greedy 1 time in 7).
"""

from __future__ import annotations

import json
import subprocess
import threading
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import child_env, free_port, fusion_argv, start_logged, stop_process, wait_port

from fusionrl.actors.exploration import EpsilonSchedule
from fusionrl.arena import world
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.core.wire import KIND_EXPERIENCE, Transitions, decode
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights
from fusionrl.models.policy import q_values
from fusionrl.replay.client import BatchFetcher

pytestmark = pytest.mark.integration

RUN = "itest-experience"
MAX_STEPS = 30  # the arena's time limit: the scripted controller grips within it most times
DECAY = 1000.0
STEP = 916  # exp(-916 / 1000) = 0.40: the schedule is neither at its start nor at its floor
SCHEDULE = EpsilonSchedule(start=1.0, end=0.05, decay_updates=DECAY)
VERSION = 5

COMMON = f"""
[arena]
max_episode_steps = {MAX_STEPS}
sensor_offline_episode_p = 0.3

[replay]
capacity = 20000
min_size_to_sample = 1000
stats_period_s = 0.5

[actor]
n_step = 1
publish_batch = 128
stats_period_s = 0.5
epsilon_start = 1.0
epsilon_end = 0.05
epsilon_decay_updates = {DECAY}
replay_wait_s = 30.0
"""

ACTORS = {
    # index: (num_envs, env steps, extra [actor] lines)
    0: (16, 16 * 150, ""),
    1: (8, 8 * 150, "guided_episode_p = 1.0\nguided_epsilon = 0.1\n"),
}


@dataclass
class Run:
    messages: list[tuple[str, Transitions]] = field(default_factory=list)
    stats: dict[str, dict[str, Any]] = field(default_factory=dict)
    samples: list[Transitions] = field(default_factory=list)
    weights_path: Path = Path()

    def experience(self, sender: str) -> Transitions:
        return Transitions.concat([t for s, t in self.messages if s == sender])


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    """Router, replay and two actors to their env-step budgets; then samples from the replay."""
    tmp = tmp_path_factory.mktemp("experience")
    out = Run(weights_path=tmp / "policy.safetensors")
    model_weights.save(
        out.weights_path,
        make_q_network("late-acc", seed=3),
        architecture="late-acc",
        version=VERSION,
        learner_step=STEP,
    )
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--run", RUN, "--connect", endpoint]
    lock = threading.Lock()

    def on_experience(sample: Any) -> None:
        header, t = decode(bytes(sample.payload.to_bytes()), expect_kind=KIND_EXPERIENCE)
        with lock:
            out.messages.append((header.sender, t))

    def on_stats(sample: Any) -> None:
        rec = json.loads(sample.payload.to_string())
        if rec.get("role") == "actor":
            with lock:
                out.stats[rec["id"]] = rec

    procs: list[subprocess.Popen[bytes]] = []
    router = subprocess.Popen(
        fusion_argv("router", "--listen", endpoint), env=child_env(), stderr=subprocess.DEVNULL
    )
    try:
        wait_port(port)
        replay_cfg = tmp / "replay.toml"
        replay_cfg.write_text(COMMON)
        with open_session(ZenohConfig(run=RUN, connect=(endpoint,))) as session:
            keys = Keys(RUN)
            subs = [
                session.declare_subscriber(keys.experience_all, on_experience),
                session.declare_subscriber(keys.stats_all, on_stats),
            ]
            log = tmp / "processes.log"
            procs.append(start_logged(["replay", *common, "--config", str(replay_cfg)], log))
            actors = []
            for index, (envs, steps, extra) in ACTORS.items():
                cfg = tmp / f"actor-{index}.toml"
                cfg.write_text(
                    COMMON + f'num_envs = {envs}\nmax_env_steps = {steps}\nweights_path = "'
                    f'{out.weights_path}"\n{extra}'
                )
                args = ["actor", *common, "--config", str(cfg), "--index", str(index)]
                actors.append(start_logged(args, log))
            procs.extend(actors)
            for proc in actors:  # each stops by itself at its budget, after its last put
                assert proc.wait(180) == 0, log.read_text()[-3000:]
            total = sum(steps for _, steps, _ in ACTORS.values())
            with BatchFetcher(session, keys, batch_size=4096, batches_per_fetch=1, prefetch=1) as s:
                out.samples = [s.sample(timeout_s=30.0) for _ in range(2)]
            for sub in subs:
                sub.undeclare()
        with lock:
            got = sum(len(t) for _, t in out.messages)
        assert got == total, f"captured {got} of {total} transitions"
        yield out
    finally:
        for proc in procs:
            stop_process(proc, 20.0)
        stop_process(router)


def _episodes(t: Transitions, sender: str) -> dict[tuple[str, int], np.ndarray]:
    """(sender, episode id) -> the row indices of its transitions in step order."""
    rows: dict[tuple[str, int], list[int]] = defaultdict(list)
    for i, eid in enumerate(t.episode_id.tolist()):
        rows[(sender, eid)].append(i)
    return {k: np.array(sorted(v, key=lambda i: t.episode_step[i])) for k, v in rows.items()}


@pytest.mark.timeout(300)
def test_successors_at_episode_ends_are_final_observations(run: Run) -> None:
    firsts: dict[bytes, tuple[str, int]] = {}  # first observation -> its episode
    ends: list[tuple[Transitions, int, tuple[str, int]]] = []
    grips = 0
    for sender in ("actor-0", "actor-1"):
        t = run.experience(sender)
        for episode, rows in _episodes(t, sender).items():
            steps = t.episode_step[rows].astype(np.int64)
            np.testing.assert_array_equal(steps, np.arange(len(rows)))  # nothing lost
            firsts[t.scans_mm[rows[0]].tobytes()] = episode
            # Within the episode s' of step k is s of step k + 1, and the sensors that are
            # offline for the episode stay so in s' too.
            np.testing.assert_array_equal(t.next_scans_mm[rows[:-1]], t.scans_mm[rows[1:]])
            np.testing.assert_array_equal(t.next_present[rows], t.present[rows])
            assert not (t.terminated[rows[:-1]] | t.truncated[rows[:-1]]).any()
            last = rows[-1]
            if t.terminated[last] or t.truncated[last]:
                ends.append((t, last, episode))
            if t.terminated[last]:
                grips += 1  # the robot gripped and did not move: s' is s
                np.testing.assert_array_equal(t.next_scans_mm[last], t.scans_mm[last])
    assert len(ends) >= 100 and grips >= 10, (len(ends), grips)
    # The s' of a last step is never the first observation of another episode (the one the
    # arena reset to); it is its own first one only after a grip at step 0.
    reset = [
        (e, int(t.episode_step[i]))
        for t, i, e in ends
        if firsts.get(t.next_scans_mm[i].tobytes(), e) != e
    ]
    assert not reset, reset


@pytest.mark.timeout(300)
def test_replay_samples_end_by_a_grip_or_the_time_limit_only(run: Run) -> None:
    t = Transitions.concat(run.samples)
    assert len(t) == 8192
    last_step = t.episode_step == MAX_STEPS - 1
    grip = t.action == world.GRIP
    # a successful grip earns the distance reward within the grip tolerance; a failed one -1
    spot = t.reward >= -0.05 / world.MAX_DISTANCE_M - 1e-6
    assert t.terminated.sum() >= 10 and t.truncated.sum() >= 10
    assert (grip & ~t.terminated).any() and (~grip & (t.reward == -1.0)).any()  # both kinds of -1
    np.testing.assert_array_equal(t.terminated, grip & spot)
    np.testing.assert_array_equal(t.truncated, last_step & ~t.terminated)
    assert not (t.terminated & t.truncated).any()
    # the replay's s' of a grip (its stored final observation) is where the robot stood
    np.testing.assert_array_equal(t.next_scans_mm[t.terminated], t.scans_mm[t.terminated])


@pytest.mark.timeout(300)
def test_the_actor_acts_with_the_epsilon_of_the_learner_step(run: Run) -> None:
    epsilon = SCHEDULE(STEP)
    assert 0.35 < epsilon < 0.45
    rec = run.stats["actor-0"]
    assert rec["actor/learner_step"] == STEP and rec["actor/weights_version"] == VERSION
    assert rec["actor/epsilon"] == pytest.approx(epsilon, abs=1e-9)
    t = run.experience("actor-0")
    assert (t.weights_version == VERSION).all()
    net = model_weights.build(model_weights.load(run.weights_path))
    greedy = q_values(net, t.scans_mm.astype(np.float32) / 1000.0, t.present).argmax(axis=1)
    explored = float(np.mean(greedy != t.action))
    # 2400 actions: the standard deviation of the share is about 0.01
    assert explored == pytest.approx(epsilon * 6 / 7, abs=0.05), (explored, epsilon)


@pytest.mark.timeout(300)
def test_the_guided_actors_demonstrations_reach_the_replay_and_its_samples(run: Run) -> None:
    """Actor 1's episodes are all the scripted controller's (10% random actions): its own
    actions travel marked as demonstrations; actor 0 is never guided and marks nothing. The
    replay stores the marks and its samples carry them."""
    guided, plain = run.experience("actor-1"), run.experience("actor-0")
    assert plain.demo is None
    assert guided.demo is not None
    assert 0.8 < float(guided.demo.mean()) < 0.97  # all but the random tenth
    share = len(guided) / (len(guided) + len(plain))
    for sample in run.samples:
        assert sample.demo is not None
        assert 0.5 * share * 0.8 < float(sample.demo.mean()) < 1.5 * share
