"""The learner role: the update rules and the learner process (Sec. V).

Public names:

- :func:`fusionrl.learner.learner.run_learner` (also ``learner.run_learner``): the learner process,
the
  zenoh shell around :func:`fusionrl.learner.learner.learner_loop`; ``fusion learner`` runs it
  (:mod:`fusionrl.learner.cli`).
- :mod:`fusionrl.learner.step` (``Learner``, ``LearnerState``): one update, pure of transport, that
the
  loop, ``fusion probe`` and ``fusion bench learner`` share.
- :mod:`fusionrl.learner.rules` (``Batch``, ``DQNConfig``, ``dqn_update``, ``refine_update``,
  ``soft_update``, ``hard_update``, ``make_optimizer``): Eq. 2 and Eq. 3 as pure functions.
- :mod:`fusionrl.learner.checkpoint` (``save_checkpoint``, ``load_checkpoint``, ``load_latest``,
  ``restore``, ``latest_checkpoint``, ``CheckpointError``, ``Checkpoints``): safetensors
  checkpoints.

Importing this package does not import torch; the submodules that need it do.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = ("POLICY_FILE", "WeightsPublisher", "learner_loop", "pick_device", "run_learner")


def __getattr__(name: str) -> Any:
    # PEP 562: ``learner.run_learner`` imports torch only when used, so `fusion replay` and the
    # other torch-free commands do not pay for it when the CLI registers `fusion learner`.
    if name not in _EXPORTS:
        raise AttributeError(f"module 'learner' has no attribute {name!r}")
    value = getattr(importlib.import_module("fusionrl.learner.learner"), name)
    globals()[name] = value
    return value


__all__ = ["POLICY_FILE", "WeightsPublisher", "learner_loop", "pick_device", "run_learner"]
