"""The seams between roles, as typing Protocols: what one role needs of another.

A role depends on these shapes, not on another role's classes: the actor loop pushes into an
:class:`ExperienceSink` (``replay.client.Inserter`` over zenoh), the learner pulls from a
:class:`BatchSource` (``replay.client.Sampler``) and pushes into a :class:`WeightsSink`
(``learner.learner.WeightsPublisher``), and the actor takes from a :class:`WeightsSource`
(``actors.weights_client.WeightsClient``). Unit tests give the loops in-memory stand-ins.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from fusion.wire import Transitions

__all__ = ["BatchSource", "ExperienceSink", "WeightsSink", "WeightsSource"]


@runtime_checkable
class ExperienceSink(Protocol):
    """Where an actor's transitions go; ``insert`` may block (back-pressure), never drops."""

    def insert(self, t: Transitions) -> None: ...

    def flush(self, timeout_s: float = 10.0) -> bool: ...


@runtime_checkable
class BatchSource(Protocol):
    """Where the learner's minibatches come from; raises on timeout, returns a full batch."""

    def sample(self, timeout_s: float | None = None) -> Transitions: ...


@runtime_checkable
class WeightsSink(Protocol):
    """Where the learner's weights go (safetensors bytes, ``models.weights.to_bytes``)."""

    def publish(self, data: bytes) -> None: ...


@runtime_checkable
class WeightsSource(Protocol):
    """Where an actor's weights come from: the newest decoded weights and their source, once."""

    def take(self) -> tuple[Any, str] | None: ...
