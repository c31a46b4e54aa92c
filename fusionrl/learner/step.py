"""One learner step, pure of transport: ``Learner.step(batch)`` is one update of Sec. V.

:class:`Learner` owns what one update needs and nothing of the network: the networks and the
optimiser (its :class:`LearnerState`, the one value a checkpoint saves and restores), the
learning-rate schedule, the rule (double DQN, Eq. 2, or DropPath refinement, Eq. 3: chosen once,
at construction, from ``learner.mode``), the slow target's update and, for a prioritized replay,
the buffer of new |TD| that goes back every ``priority_period_updates`` updates to a
:class:`fusionrl.core.seams.PrioritySink`. Where the batches come from and where the weights go is
the caller's: ``fusionrl.learner.learner.learner_loop`` over zenoh, ``fusionrl.app.probe`` in one
process, the bench and the unit tests on synthetic batches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from fusionrl.core.config import LearnerConfig
from fusionrl.core.seams import PrioritySink
from fusionrl.learner import rules

__all__ = ["Learner", "LearnerState", "build_state"]


@dataclass
class LearnerState:
    """Everything a learner's updates change: what a checkpoint saves and restores.

    ``weights_version`` counts the weights published so far (it only rises, across restarts
    too: docs/actor-learner.md); ``learner_step`` the updates applied.
    """

    online: nn.Module
    target: nn.Module
    optimizer: torch.optim.Optimizer
    learner_step: int = 0
    weights_version: int = 0


def build_state(
    cfg: LearnerConfig, device: torch.device, *, seed: int | None = None
) -> tuple[LearnerState, nn.Module | None]:
    """A fresh state for ``cfg`` (networks seeded with ``seed``, default ``learner.seed``) and
    the frozen teacher of mode refine (None in mode dqn)."""
    from fusionrl.models import make_q_network
    from fusionrl.models import weights as model_weights

    torch.manual_seed(cfg.seed if seed is None else seed)
    online = make_q_network(cfg.architecture).to(device)
    teacher = None
    if cfg.mode == "refine":
        # Eq. 3: the student starts from the converged teacher theta* and regresses its Q-values.
        if not cfg.teacher:
            raise ValueError("learner.teacher: mode=refine needs a teacher weights file")
        teacher = model_weights.build(model_weights.load(cfg.teacher)).to(device).eval()
        for p in teacher.parameters():
            p.requires_grad_(False)
        try:
            online.load_state_dict(teacher.state_dict())
        except RuntimeError as exc:
            raise ValueError(
                f"learner.teacher {cfg.teacher} does not fit architecture "
                f"{cfg.architecture!r}: {exc}"
            ) from exc
    target = make_q_network(cfg.architecture).to(device)
    target.load_state_dict(online.state_dict())
    target.eval()
    online.train()
    state = LearnerState(online, target, rules.make_optimizer(online, cfg.lr))
    return state, teacher


class _PriorityBuffer:
    """The new |TD| of prioritized minibatches, sent in one message every ``period`` updates.

    ``dqn_update`` writes each minibatch's |TD| into a slice of one buffer on the learner's
    device, so sending costs one copy to the host per ``period`` updates, not one per update.
    """

    def __init__(self, sink: PrioritySink | None, *, period: int, device: torch.device) -> None:
        self._sink = sink
        self._period = period
        self._device = device
        self._td: torch.Tensor | None = None
        self._index: list[np.ndarray] = []
        self._filled = 0

    def slot(self, index: np.ndarray) -> torch.Tensor:
        """Where the |TD| of the minibatch named by ``index`` (insert indices) goes."""
        n = len(index)
        if self._td is None or self._td.shape[0] < self._filled + n:
            grown = torch.empty(max(self._period * n, self._filled + n), device=self._device)
            if self._td is not None:
                grown[: self._filled] = self._td[: self._filled]
            self._td = grown
        out = self._td[self._filled : self._filled + n]
        self._index.append(index)
        self._filled += n
        return out

    def after_update(self, learner_step: int, total_updates: int) -> None:
        """Send once ``period`` minibatches are collected, with the learner's progress."""
        if len(self._index) < self._period or self._td is None:
            return
        if self._sink is not None:
            td_abs = self._td[: self._filled].cpu().numpy()
            self._sink.send(
                np.concatenate(self._index),
                td_abs,
                learner_step=learner_step,
                total_updates=total_updates,
            )
        self._index.clear()
        self._filled = 0


# An update rule: (learner, batch, where |TD| goes or None) -> metrics.
_Rule = Callable[["Learner", rules.Batch, "torch.Tensor | None"], dict[str, float]]


def _dqn_rule(
    learner: Learner, batch: rules.Batch, td_abs: torch.Tensor | None
) -> dict[str, float]:
    """Eq. 2 (double DQN), then the slow target's move (soft every update, or a hard copy)."""
    s, cfg = learner.state, learner.cfg
    metrics = rules.dqn_update(
        s.online, s.target, s.optimizer, batch, learner.dqn, td_abs_out=td_abs, aux=learner.aux
    )
    if cfg.target_update == "soft":
        rules.soft_update(s.target, s.online, cfg.target_tau)
    elif (s.learner_step + 1) % cfg.target_period_updates == 0:
        rules.hard_update(s.target, s.online)
    return metrics


def _refine_rule(
    learner: Learner, batch: rules.Batch, _td_abs: torch.Tensor | None
) -> dict[str, float]:
    """Eq. 3: the student regresses the frozen teacher through DropPath and ray dropout."""
    s, cfg = learner.state, learner.cfg
    if learner.teacher is None:
        raise ValueError("learner.mode=refine needs its teacher network")
    return rules.refine_update(
        s.online,
        learner.teacher,
        s.optimizer,
        batch,
        droppath=learner.droppath,
        ray_dropout=learner.ray_dropout,
        huber_delta=cfg.huber_delta,
    )


_RULES: dict[str, _Rule] = {"dqn": _dqn_rule, "refine": _refine_rule}


class Learner:
    """One update per :meth:`step`; the state in :attr:`state`, the rule fixed at construction.

    ``priorities`` receives the new |TD| of prioritized minibatches (those whose ``batch.index``
    is set) every ``learner.priority_period_updates`` updates; None drops them.
    """

    def __init__(
        self,
        cfg: LearnerConfig,
        *,
        device: torch.device | None = None,
        seed: int | None = None,
        priorities: PrioritySink | None = None,
    ) -> None:
        from fusionrl.models import DropPath, RayDropout

        self.cfg = cfg
        self.device = device or torch.device("cpu")
        self.state, self.teacher = build_state(cfg, self.device, seed=seed)
        self.dqn = rules.DQNConfig.from_settings(cfg)
        self.droppath = DropPath(p=cfg.droppath_p).train()
        self.ray_dropout = RayDropout(p=cfg.ray_dropout_p).train()
        self._rule = _RULES[cfg.mode]
        self.pretrain_steps = 0  # pre-training updates applied (pretrain_step)
        # the bearing pre-training's result (fusionrl.learner.pretrain), for the stats record
        self.pretrained: dict[str, float] | None = None
        self._prioritized = cfg.mode == "dqn"  # refinement regresses a teacher: no |TD|
        # the arena's 180-degree symmetry as augmentation (learner.corner_swap_p), own stream
        self._swap_p = cfg.corner_swap_p if cfg.mode == "dqn" else 0.0
        self._swap_gen = torch.Generator(device="cpu").manual_seed(
            (0 if seed is None else seed) + 90_001
        )
        # sensor dropout in DQN (learner.dqn_droppath_p), its own stream too
        self._drop_p = cfg.dqn_droppath_p if cfg.mode == "dqn" else 0.0
        self._drop_gen = torch.Generator(device="cpu").manual_seed(
            (0 if seed is None else seed) + 90_002
        )
        self._scheduled = rules.scheduled(cfg.lr_final, cfg.lr_warmup_updates)
        self._priorities = _PriorityBuffer(
            priorities, period=cfg.priority_period_updates, device=self.device
        )
        # the privileged auxiliary loss (double DQN only; its head is not in the weights)
        self.aux = (
            rules.AuxLoss(
                self.state.online,
                weight=cfg.aux_weight,
                hidden=cfg.aux_hidden,
                batches=cfg.aux_batches,
            )
            if cfg.aux_weight > 0 and cfg.mode == "dqn"
            else None
        )

    @property
    def learner_step(self) -> int:
        return self.state.learner_step

    @property
    def done(self) -> bool:
        return self.state.learner_step >= self.cfg.total_updates

    def step(self, batch: rules.Batch) -> dict[str, float]:
        """One update on ``batch``; returns the rule's metrics (``rules.DQN_METRICS`` or
        ``rules.REFINE_METRICS``)."""
        cfg, s = self.cfg, self.state
        if self._scheduled:  # annealed, or warmed up: the configured run's schedule
            rules.set_learning_rate(
                s.optimizer,
                rules.learning_rate(
                    s.learner_step,
                    lr=cfg.lr,
                    lr_final=cfg.lr_final,
                    total_updates=cfg.total_updates,
                    warmup_updates=cfg.lr_warmup_updates,
                ),
            )
        td_abs = None
        if self._prioritized and batch.index is not None:  # prioritized: |TD| goes back
            td_abs = self._priorities.slot(batch.index)
        metrics = self._rule(self, self._augmented(batch), td_abs)
        s.learner_step += 1
        if td_abs is not None:
            self._priorities.after_update(s.learner_step, cfg.total_updates)
        return metrics

    def pretrain_step(self, batch: rules.Batch) -> dict[str, float]:
        """One pre-training update on a batch of demonstrations (``learner.pretrain_updates``):
        the rule's losses at the optimiser's current learning rate, the target's move; neither
        the schedules nor ``learner_step`` advance, and no |TD| goes back."""
        self.pretrain_steps += 1
        return self._rule(self, self._augmented(batch), None)

    def swap_rows(self, n: int) -> torch.Tensor | None:
        """(n,) bool on the learner's device: the rows whose corners swap
        (``learner.corner_swap_p``, drawn from the learner's own stream); None when off."""
        if self._swap_p <= 0:
            return None
        rows = torch.rand(n, generator=self._swap_gen) < self._swap_p
        return rows.to(self.device)

    def kept_sensors(self, n: int) -> torch.Tensor | None:
        """(n, 3) bool on the learner's device: the sensors each row keeps
        (``learner.dqn_droppath_p``: each corner dropped with that probability, the robot's
        lidar always kept; drawn from the learner's own stream); None when off."""
        if self._drop_p <= 0:
            return None
        keep = torch.rand(n, 3, generator=self._drop_gen) >= self._drop_p
        keep[:, 0] = True
        return keep.to(self.device)

    def _augmented(self, batch: rules.Batch) -> rules.Batch:
        rows = self.swap_rows(len(batch))
        out = batch if rows is None else batch.corners_swapped(rows)
        keep = self.kept_sensors(len(out))
        return out if keep is None else out.sensors_dropped(keep)

    def next_weights(self) -> bytes:
        """The online network as the next weights version (safetensors bytes); counts it."""
        from fusionrl.models import weights as model_weights

        s = self.state
        s.weights_version += 1
        return model_weights.to_bytes(
            s.online,
            architecture=self.cfg.architecture,
            version=s.weights_version,
            learner_step=s.learner_step,
        )

    def describe(self) -> dict[str, Any]:
        """The learner's fixed facts for its stats record."""
        facts: dict[str, Any] = {
            "mode": self.cfg.mode,
            "architecture": self.cfg.architecture,
            "device": str(self.device),
        }
        if self.pretrained is not None:
            facts["pretrained"] = self.pretrained
        return facts
