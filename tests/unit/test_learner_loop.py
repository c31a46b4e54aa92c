"""The learner's step and loop without zenoh: in-memory batch source, weights and stats sinks.

``fusionrl.learner.learner.learner_loop`` is the loop ``fusion learner`` runs; here it takes
stand-ins for the seams of ``fusionrl/core/seams.py``, so what it publishes, when, and what a
checkpoint holds are checked without a router.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest
import torch
from conftest import random_transitions

from fusionrl.core.config import LearnerConfig
from fusionrl.core.seams import BatchSource, PrioritySink, StatsSink, WeightsSink
from fusionrl.core.wire import Transitions
from fusionrl.learner.checkpoint import Checkpoints
from fusionrl.learner.learner import learner_loop
from fusionrl.learner.rules import DQN_METRICS, REFINE_METRICS, Batch
from fusionrl.learner.step import Learner
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights

BATCH = 8


def _transitions(n: int, seed: int, *, prioritized: bool = False) -> Transitions:
    t = random_transitions(n, seed)
    if prioritized:
        t.sample_index = np.arange(seed * n, (seed + 1) * n, dtype=np.uint64)
        t.sample_weight = np.full(n, 0.5, dtype=np.float32)
    return t


class Batches:
    """A replay stand-in: a fresh batch per call; every ``timeout_every``-th call times out."""

    def __init__(self, *, prioritized: bool = False, timeout_every: int = 0) -> None:
        self.calls = 0
        self.prioritized = prioritized
        self.timeout_every = timeout_every

    def sample(self, timeout_s: float | None = None) -> Transitions:
        self.calls += 1
        if self.timeout_every and self.calls % self.timeout_every == 0:
            raise TimeoutError("nothing to sample")
        return _transitions(BATCH, self.calls, prioritized=self.prioritized)


class Weights:
    def __init__(self) -> None:
        self.published: list[Any] = []

    def publish(self, data: bytes) -> None:
        self.published.append(model_weights.from_bytes(data))


class Stats:
    def __init__(self) -> None:
        self.records: list[dict[str, Any]] = []

    def due(self, period_s: float) -> bool:
        return True

    def publish(self, record: dict[str, Any]) -> None:
        self.records.append(record)


class Priorities:
    def __init__(self) -> None:
        self.sent: list[tuple[np.ndarray, np.ndarray, int, int]] = []

    def send(
        self, index: np.ndarray, td_abs: np.ndarray, *, learner_step: int, total_updates: int
    ) -> None:
        self.sent.append((index, td_abs, learner_step, total_updates))


def _cfg(**kw: Any) -> LearnerConfig:
    base: dict[str, Any] = {
        "architecture": "single",
        "batch_size": BATCH,
        "device": "cpu",
        "total_updates": 5,
        "publish_period_updates": 2,
    }
    return LearnerConfig(**{**base, **kw})


def test_the_stand_ins_are_the_seams() -> None:
    assert isinstance(Batches(), BatchSource)
    assert isinstance(Weights(), WeightsSink)
    assert isinstance(Stats(), StatsSink)
    assert isinstance(Priorities(), PrioritySink)


def test_the_loop_publishes_at_start_every_period_and_at_the_end(tmp_path) -> None:
    learner = Learner(_cfg())
    weights, stats, batches = Weights(), Stats(), Batches(timeout_every=3)
    ckpts = Checkpoints(tmp_path, architecture="single")
    last = learner_loop(
        learner,
        batches=batches,
        weights=weights,
        stats_sink=stats,
        stop=threading.Event(),
        checkpoints=ckpts,
    )
    assert last["learner/learner_steps"] == 5 and last["learner/done"] is True
    assert last["learner/mode"] == "dqn" and stats.records[-1] == last
    # versions only rise; each carries the learner step it was taken at
    assert [w.version for w in weights.published] == [1, 2, 3, 4]
    assert [w.learner_step for w in weights.published] == [0, 2, 4, 5]
    assert batches.calls == 7  # two of them timed out and stepped nothing
    # the last checkpoint is the state: a new learner resumes from it
    again = Learner(_cfg())
    assert Checkpoints(tmp_path, architecture="single").restore_latest(again.state) is not None
    assert again.learner_step == 5 and again.state.weights_version == 4
    for a, b in zip(
        again.state.online.parameters(), learner.state.online.parameters(), strict=True
    ):
        torch.testing.assert_close(a, b)


def test_the_loop_stops_when_asked() -> None:
    stop = threading.Event()
    stop.set()
    weights = Weights()
    last = learner_loop(
        Learner(_cfg()), batches=Batches(), weights=weights, stats_sink=Stats(), stop=stop
    )
    assert last["learner/learner_steps"] == 0 and last["learner/done"] is False
    assert [w.version for w in weights.published] == [1, 2]  # the first and the last


def test_prioritized_batches_send_their_td_every_period() -> None:
    sink = Priorities()
    learner = Learner(_cfg(priority_period_updates=2), priorities=sink)
    learner_loop(
        learner,
        batches=Batches(prioritized=True),
        weights=Weights(),
        stats_sink=Stats(),
        stop=threading.Event(),
    )
    assert [(len(i), step, total) for i, _td, step, total in sink.sent] == [
        (2 * BATCH, 2, 5),
        (2 * BATCH, 4, 5),
    ]
    index, td, _, _ = sink.sent[0]
    assert index.tolist() == list(range(BATCH, 3 * BATCH))  # the batches' own insert indices
    assert np.all(np.isfinite(td)) and np.all(td >= 0) and td.any()


def test_uniform_batches_send_no_priorities() -> None:
    sink = Priorities()
    learner_loop(
        Learner(_cfg(), priorities=sink),
        batches=Batches(),
        weights=Weights(),
        stats_sink=Stats(),
        stop=threading.Event(),
    )
    assert sink.sent == []


def test_the_hard_target_moves_only_every_period() -> None:
    learner = Learner(_cfg(target_update="hard", target_period_updates=3))
    batch = Batch.from_transitions(_transitions(BATCH, 1))
    before = [p.clone() for p in learner.state.target.parameters()]
    learner.step(batch)
    learner.step(batch)
    for a, b in zip(learner.state.target.parameters(), before, strict=True):
        torch.testing.assert_close(a, b)
    learner.step(batch)  # the third update copies the online network
    for a, b in zip(
        learner.state.target.parameters(), learner.state.online.parameters(), strict=True
    ):
        torch.testing.assert_close(a, b)


def test_the_learning_rate_follows_the_configured_run() -> None:
    learner = Learner(_cfg(lr=1e-3, lr_final=1e-4, total_updates=10))
    batch = Batch.from_transitions(_transitions(BATCH, 1))
    for _ in range(5):
        learner.step(batch)
    # the rate of update 4 (0-based): 1e-3 + (1e-4 - 1e-3) * 4 / 10
    assert learner.state.optimizer.param_groups[0]["lr"] == pytest.approx(6.4e-4)


def test_the_rule_is_chosen_by_the_mode(tmp_path) -> None:
    dqn = Learner(_cfg()).step(Batch.from_transitions(_transitions(BATCH, 1)))
    assert set(dqn) == set(DQN_METRICS)
    path = tmp_path / "teacher.safetensors"
    model_weights.save(
        path, make_q_network("late-acc", seed=1), architecture="late-acc", version=1, learner_step=0
    )
    refine = Learner(_cfg(mode="refine", architecture="acc-dp", teacher=str(path)))
    assert set(refine.step(Batch.from_transitions(_transitions(BATCH, 1)))) == set(REFINE_METRICS)
