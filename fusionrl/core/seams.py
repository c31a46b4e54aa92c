"""The seams between roles, as typing Protocols: what one role needs of another.

A role depends on these shapes, not on another role's classes: the actor loop
(``fusionrl.actors.actor.actor_loop``) pushes into an :class:`ExperienceSink`
(``fusionrl.replay.client.Inserter`` over zenoh) and takes from a :class:`WeightsSource`
(``fusionrl.actors.weights_client.WeightsClient``); the learner loop
(``fusionrl.learner.learner.learner_loop``) pulls from a :class:`BatchSource`
(``fusionrl.replay.client.BatchFetcher``), pushes into a :class:`WeightsSink`
(``fusionrl.learner.learner.WeightsPublisher``) and sends new priorities to a :class:`PrioritySink`
(``fusionrl.replay.client.PrioritySender``). Unit tests give the loops in-memory stand-ins, and
``fusion probe`` joins the two steps with an in-process replay table that is a sink and a source at
once.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from fusionrl.core.wire import Transitions

__all__ = [
    "BatchSource",
    "ExperienceSink",
    "PrioritySink",
    "StatsSink",
    "WeightsSink",
    "WeightsSource",
]


@runtime_checkable
class ExperienceSink(Protocol):
    """Where an actor's transitions go; ``insert`` may block (back-pressure), never drops."""

    def insert(self, t: Transitions) -> None: ...

    def flush(self, timeout_s: float = 10.0) -> bool: ...


@runtime_checkable
class BatchSource(Protocol):
    """Where the learner's minibatches come from; raises a ``TimeoutError`` on timeout, returns
    a full batch."""

    def sample(self, timeout_s: float | None = None) -> Transitions: ...


@runtime_checkable
class WeightsSink(Protocol):
    """Where the learner's weights go (safetensors bytes, ``fusionrl.models.weights.to_bytes``)."""

    def publish(self, data: bytes) -> None: ...


@runtime_checkable
class WeightsSource(Protocol):
    """Where an actor's weights come from: the newest decoded weights and their source, once."""

    def take(self) -> tuple[Any, str] | None: ...

    def wait_fresh(self, timeout_s: float) -> bool:
        """Sleep until newer weights wait to be taken, at most ``timeout_s``; True if so."""
        ...


@runtime_checkable
class PrioritySink(Protocol):
    """Where a learner's new |TD| of prioritized samples go, with the learner's progress."""

    def send(
        self, index: np.ndarray, td_abs: np.ndarray, *, learner_step: int, total_updates: int
    ) -> None: ...


@runtime_checkable
class StatsSink(Protocol):
    """Where a loop's ~1 Hz stats records go (``fusionrl.core.stats.Announcer`` over zenoh)."""

    def due(self, period_s: float) -> bool: ...

    def publish(self, record: dict[str, Any]) -> None: ...
