"""The learner bench times a recipe's whole update: a recipe whose losses read the simulator's
view of the can (the aux loss, the turn margin) gets minibatches that carry it, so its loss runs
in what is timed (``fusion bench learner --config``)."""

from __future__ import annotations

import torch

from fusionrl.core.config import LearnerConfig
from fusionrl.learner.bench import synthetic_batch
from fusionrl.learner.step import Learner


def test_a_privileged_recipe_is_timed_with_its_loss() -> None:
    cpu = torch.device("cpu")
    plain = synthetic_batch(16, cpu)
    assert plain.can_robot is None
    batch = synthetic_batch(16, cpu, privileged=True)
    assert batch.can_robot is not None and batch.can_robot.shape == (16, 2)
    assert bool(torch.isfinite(batch.can_robot).all())
    cfg = LearnerConfig(architecture="late-acc", batch_size=16, aux_weight=10.0, seed=0)
    assert cfg.privileged
    learner = Learner(cfg, device=cpu)
    metrics = learner.step(batch)
    assert metrics["aux_loss"] > 0.0  # the aux loss ran on the bench's rows
    assert Learner(cfg, device=cpu).step(plain)["aux_loss"] == 0.0  # and not without the view
