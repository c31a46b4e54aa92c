"""The learner role: the update rules and the learner process (Sec. V).

Public names:

- :func:`learner.learner.run_learner` (also ``learner.run_learner``): the learner's loop;
  ``fusion learner`` runs it (:mod:`learner.cli`).
- :mod:`learner.rules` (``Batch``, ``DQNConfig``, ``dqn_update``, ``refine_update``,
  ``soft_update``, ``hard_update``, ``make_optimizer``): Eq. 2 and Eq. 3 as pure functions.
- :mod:`learner.checkpoint` (``save_checkpoint``, ``load_checkpoint``, ``load_latest``,
  ``restore``, ``latest_checkpoint``, ``CheckpointError``): safetensors checkpoints.

Importing this package does not import torch; the submodules that need it do.
"""

from __future__ import annotations

from learner.learner import POLICY_FILE, WeightsPublisher, pick_device, run_learner

__all__ = ["POLICY_FILE", "WeightsPublisher", "pick_device", "run_learner"]
