"""The replay service and its client library (docs/replay.md).

Public names: the client side that actors and the learner import (:class:`Inserter`,
:class:`BatchFetcher`, :class:`PrioritySender`, :func:`info` and their timeouts) and the service
entry point :func:`serve`. The pure parts (:class:`Storage`, :class:`UniformSampler`,
:class:`PrioritizedSampler`, :class:`SumTree`, :class:`RateLimiter`) are importable for tests and
tools. Imports are lazy so ``import replay`` pulls in neither zenoh nor numpy.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "BackPressureTimeout",
    "BatchFetcher",
    "InfoTimeout",
    "Inserter",
    "PrioritizedSampler",
    "PrioritySender",
    "RateLimiter",
    "SampleTimeout",
    "Storage",
    "SumTree",
    "UniformSampler",
    "info",
    "serve",
]

_WHERE = {
    "BackPressureTimeout": "fusionrl.replay.client",
    "InfoTimeout": "fusionrl.replay.client",
    "Inserter": "fusionrl.replay.client",
    "SampleTimeout": "fusionrl.replay.client",
    "BatchFetcher": "fusionrl.replay.client",
    "PrioritySender": "fusionrl.replay.client",
    "info": "fusionrl.replay.client",
    "serve": "fusionrl.replay.service",
    "Storage": "fusionrl.replay.storage",
    "UniformSampler": "fusionrl.replay.sampling",
    "PrioritizedSampler": "fusionrl.replay.sampling",
    "SumTree": "fusionrl.replay.sumtree",
    "RateLimiter": "fusionrl.replay.sampling",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'replay' has no attribute {name!r}")
