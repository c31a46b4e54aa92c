"""The Q-networks of Table I (Sec. IV), DropPath (Sec. IV-C), weights files and ONNX export.

``models`` imports torch and nothing of ours but ``fusion``. Heavy work happens only when a
function is called; importing this package builds nothing.
"""

from __future__ import annotations

from models.droppath import DropPath, RayDropout
from models.networks import (
    ARCHITECTURES,
    NUM_ACTIONS,
    NUM_BEAMS,
    NUM_SENSORS,
    PARAMETER_COUNTS,
    QNetwork,
    make_q_network,
    parameter_count,
    validate_architecture,
)

__all__ = [
    "ARCHITECTURES",
    "NUM_ACTIONS",
    "NUM_BEAMS",
    "NUM_SENSORS",
    "PARAMETER_COUNTS",
    "DropPath",
    "QNetwork",
    "RayDropout",
    "make_q_network",
    "parameter_count",
    "validate_architecture",
]
