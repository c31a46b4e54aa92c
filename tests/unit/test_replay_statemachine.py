"""Hypothesis state machine: the storage against a bounded-deque model.

Actors with K interleaved arenas insert batches whose episodes continue, end, or skip a step
(a lost message); the table is sampled and snapshotted/restored at random points. With ample
observation rows the table must equal ``deque(maxlen=capacity)`` exactly; with tight rows it
must hold a suffix of everything inserted, at least ``guaranteed_size`` of it. In both cases
every stored s and s' must be the bytes that were inserted: a transition pointing at a recycled
observation row would fail here.
"""

from __future__ import annotations

import collections
import os
import shutil
import tempfile
from dataclasses import dataclass

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from fusionrl.core.wire import Transitions
from fusionrl.replay.sampling import UniformSampler
from fusionrl.replay.snapshot import restore_latest, write_snapshot
from fusionrl.replay.storage import Storage

SENSORS, BEAMS, ENVS = 1, 4, 2


@dataclass
class Item:
    reward: float
    eid: int
    step: int
    obs: bytes
    next_obs: bytes


class ReplayMachine(RuleBasedStateMachine):
    @initialize(capacity=st.integers(1, 24), tight=st.booleans(), extra=st.integers(2, 24))
    def setup(self, capacity: int, tight: bool, extra: int) -> None:
        self.tight = tight
        if tight:
            self.storage = Storage(
                capacity, obs_rows=capacity + extra, sensors=SENSORS, beams=BEAMS
            )
        else:  # rows never bind: 4 C rows of churn + a link window of C (see module docstring)
            self.storage = Storage(
                capacity,
                obs_rows=5 * capacity + 2,
                link_window_rows=capacity,
                sensors=SENSORS,
                beams=BEAMS,
            )
        self.model: collections.deque[Item] = collections.deque(maxlen=capacity)
        self.inserted: list[Item] = []
        self.rng = np.random.default_rng(0)
        self.obs: dict[tuple[int, int], np.ndarray] = {}
        self.next_eid = 0
        self.actors: dict[str, list[list[int]]] = {}  # sender -> per env [eid, step]
        self.counter = 0
        # tmpfs where there is one: fsync on this machine's disk costs tens of milliseconds.
        shm = "/dev/shm" if os.path.isdir("/dev/shm") else None
        self.snapdir = tempfile.mkdtemp(prefix="replay-sm-", dir=shm)

    def teardown(self) -> None:
        if hasattr(self, "snapdir"):
            shutil.rmtree(self.snapdir, ignore_errors=True)

    def _observation(self, eid: int, step: int) -> np.ndarray:
        if (eid, step) not in self.obs:
            self.obs[(eid, step)] = self.rng.integers(0, 5601, (SENSORS + 1, BEAMS)).astype(
                np.uint16
            )
        return self.obs[(eid, step)]  # row 0..S-1: scans; last row: present bits

    def _new_episode(self) -> list[int]:
        self.next_eid += 1
        return [self.next_eid, 0]

    @rule(
        actor=st.sampled_from(["a", "b", "c"]),
        plan=st.lists(st.sampled_from(["go", "go", "go", "end", "skip"]), min_size=1, max_size=12),
    )
    def insert(self, actor: str, plan: list[str]) -> None:
        envs = self.actors.setdefault(actor, [self._new_episode() for _ in range(ENVS)])
        t = Transitions.empty(len(plan), sensors=SENSORS, beams=BEAMS)
        items = []
        for i, what in enumerate(plan):
            env = envs[i % ENVS]
            if what == "skip":
                env[1] += 1  # the previous message of this episode was lost
            eid, step = env
            o, no = self._observation(eid, step), self._observation(eid, step + 1)
            t.scans_mm[i], t.present[i] = o[:SENSORS], o[SENSORS, :SENSORS] % 2 == 1
            t.next_scans_mm[i], t.next_present[i] = no[:SENSORS], no[SENSORS, :SENSORS] % 2 == 1
            t.episode_id[i], t.episode_step[i] = eid, step
            t.terminated[i] = what == "end"
            t.reward[i] = self.counter
            self.counter += 1
            items.append(
                Item(float(t.reward[i]), eid, step, _obs_bytes(t, i, False), _obs_bytes(t, i, True))
            )
            if what == "end":
                envs[i % ENVS] = self._new_episode()
            else:
                env[1] += 1
        self.storage.insert(t, sender=actor)
        self.model.extend(items)
        self.inserted.extend(items)

    @precondition(lambda self: self.storage.size > 0)
    @rule(n=st.integers(1, 16), seed=st.integers(0, 100))
    def sample(self, n: int, seed: int) -> None:
        offsets = UniformSampler(seed).offsets(self.storage.size, n)
        got = self.storage.gather(offsets)
        live = self.inserted[len(self.inserted) - self.storage.size :]
        for j, off in enumerate(offsets.tolist()):
            assert float(got.reward[j]) == live[off].reward
            assert _obs_bytes(got, j, False) == live[off].obs
            assert _obs_bytes(got, j, True) == live[off].next_obs

    @rule()
    def snapshot_and_restore(self) -> None:
        write_snapshot(self.storage, self.snapdir, keep=1)
        fresh = Storage(
            self.storage.capacity,
            obs_rows=self.storage.obs_rows,
            link_window_rows=self.storage.link_window_rows,
            sensors=SENSORS,
            beams=BEAMS,
        )
        path, _, problems = restore_latest(self.snapdir, fresh)
        assert path is not None and problems == []
        self.storage = fresh

    @invariant()
    def matches_the_model(self) -> None:
        if not hasattr(self, "storage"):
            return
        s = self.storage
        assert 0 <= s.size <= s.capacity
        if self.tight:
            expected = self.inserted[len(self.inserted) - s.size :] if s.size else []
            assert s.size >= min(len(self.inserted), s.guaranteed_size)
        else:
            expected = list(self.model)
            assert s.evicted_for_rows == 0
        assert s.size == len(expected)
        got = s.all()
        assert got.reward.tolist() == [it.reward for it in expected]
        for i, it in enumerate(expected):
            assert (int(got.episode_id[i]), int(got.episode_step[i])) == (it.eid, it.step)
            assert _obs_bytes(got, i, False) == it.obs
            assert _obs_bytes(got, i, True) == it.next_obs


def _obs_bytes(t: Transitions, i: int, nxt: bool) -> bytes:
    scans = t.next_scans_mm if nxt else t.scans_mm
    present = t.next_present if nxt else t.present
    return scans[i].tobytes() + present[i].astype(np.uint8).tobytes()


ReplayMachine.TestCase.settings = settings(max_examples=60, stateful_step_count=30, deadline=None)
TestReplayStateMachine = ReplayMachine.TestCase
