"""The Q-networks of Table I (Sec. IV), DropPath (Sec. IV-C), weights files and ONNX export.

``models`` imports torch and nothing of ours but the core (:mod:`fusionrl.core`). Heavy work
happens only when a function is called; importing this package builds nothing.
"""

from __future__ import annotations

import importlib
from typing import Any

# Public name -> submodule. Resolved on first use (PEP 562), so that importing ``models`` (as
# ``fusion``'s CLI does to register ``fusion export``) does not import torch.
_EXPORTS = {
    "DropPath": "fusionrl.models.droppath",
    "RayDropout": "fusionrl.models.droppath",
    **{
        name: "fusionrl.models.networks"
        for name in (
            "ALL_ARCHITECTURES",
            "ARCHITECTURES",
            "NUM_ACTIONS",
            "NUM_BEAMS",
            "NUM_SENSORS",
            "PARAMETER_COUNTS",
            "PREV_ACTIONS",
            "PREV_NONE",
            "PairPath",
            "QNetwork",
            "make_q_network",
            "parameter_count",
            "takes_prev_action",
            "validate_architecture",
        )
    },
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'models' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "ALL_ARCHITECTURES",
    "ARCHITECTURES",
    "NUM_ACTIONS",
    "NUM_BEAMS",
    "NUM_SENSORS",
    "PARAMETER_COUNTS",
    "PREV_ACTIONS",
    "PREV_NONE",
    "DropPath",
    "PairPath",
    "QNetwork",
    "RayDropout",
    "make_q_network",
    "parameter_count",
    "takes_prev_action",
    "validate_architecture",
]
