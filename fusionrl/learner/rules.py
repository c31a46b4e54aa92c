"""The learning rules as pure functions of (networks, optimiser, batch): Eq. 2 and Eq. 3.

:func:`dqn_update` is one double-DQN step (Sec. V-A: Eq. 2 with double Q-learning, pseudo-Huber
loss, RMSProp lr 1e-4, batch 32); :func:`refine_update` is one DropPath refinement step (Eq. 3).
Both return a dict of float metrics. The target network's slow update is a separate call
(:func:`soft_update` or :func:`hard_update`), so the caller picks the schedule.

Every network trains through ONE declared gradient path, ``pair_forward`` / ``pair_backward``
of :class:`fusionrl.models.networks.PairPath` (autograd by default; late-acc's fused pass over [s;
s']). The optimiser is :mod:`fusionrl.learner.optimizer` (re-exported here: :func:`make_optimizer`).

Speed (``fusion bench learner``, docs/models.md): one forward of the online network on s and s'
together (late-acc), the loss's gradient by hand, a fused RMSProp step, the metrics read back
in one ``tolist()``, and one in-place ``lerp_`` over a flat buffer for the soft target update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, cast

import numpy as np
import torch
from torch import nn

from fusionrl.core.spec import ACTIONS
from fusionrl.learner.optimizer import (
    RMSPROP_ALPHA,
    RMSPROP_EPS,
    FusedRMSprop,
    make_optimizer,
    pack_parameters,
    packed,
)
from fusionrl.models import PairPath, QNetwork, takes_prev_action

ROTATE_CW, ROTATE_CCW = ACTIONS.index("rotate_cw"), ACTIONS.index("rotate_ccw")

if TYPE_CHECKING:
    from fusionrl.core.config.learner import LearnerConfig
    from fusionrl.core.wire import Transitions

__all__ = [
    "DQN_METRICS",
    "REFINE_METRICS",
    "RMSPROP_ALPHA",
    "RMSPROP_EPS",
    "AuxLoss",
    "Batch",
    "DQNConfig",
    "FusedRMSprop",
    "advantage_learning_target",
    "double_dqn_target",
    "dqn_update",
    "hard_update",
    "make_optimizer",
    "pack_parameters",
    "pseudo_huber",
    "pseudo_huber_td",
    "swap_corners",
    "refine_update",
    "soft_update",
    "td_loss",
]

DQN_METRICS = (
    "loss",
    "avg_max_q",
    "avg_q_taken",
    "avg_target",
    "td_abs",
    "grad_norm",
    "margin_loss",
    "demo_share",
    "aux_loss",
    "aux_side_acc",
    "turn_loss",
    "turn_share",
)
REFINE_METRICS = ("loss", "avg_max_q", "teacher_avg_max_q", "kept_remote_frac")


@dataclass
class Batch:
    """A minibatch as torch tensors, in metres; the learner's unit of work."""

    scans: torch.Tensor  # (B, 3, 128) float32 metres
    present: torch.Tensor  # (B, 3) bool
    action: torch.Tensor  # (B,) int64
    reward: torch.Tensor  # (B,) float32
    next_scans: torch.Tensor  # (B, 3, 128) float32 metres
    next_present: torch.Tensor  # (B, 3) bool
    terminated: torch.Tensor  # (B,) bool: the episode ended, do not bootstrap
    truncated: torch.Tensor  # (B,) bool: the time limit cut it, still bootstrap
    # (B,) float32 bootstrap discount per sample (gamma^k for k-step returns); None: cfg.gamma
    discount: torch.Tensor | None = None
    # (B,) float32 importance-sampling weights of a prioritized replay; None: uniform, all 1
    weight: torch.Tensor | None = None
    # (B,) the replay's insert indices of a prioritized replay's samples (host memory: they
    # go back with the new |TD|); None: uniform
    index: np.ndarray | None = None
    # (B,) bool: the action was the scripted controller's (a demonstration); None: none
    demo: torch.Tensor | None = None
    # (B, 2) float32: the can in the robot's frame at s, the simulator's privileged view (NaN
    # rows: unknown); None: the batch carries none (wire.Transitions.can_robot)
    can_robot: torch.Tensor | None = None
    # (B,) int64: the previous actions of s and of s' (0..6, PREV_NONE: an episode's first
    # state), for a network that reads them; None: the batch carries none
    prev_action: torch.Tensor | None = None
    next_prev_action: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def from_transitions(
        cls, t: Transitions, device: torch.device | str = "cpu", *, gamma: float | None = None
    ) -> Batch:
        """Wire batch (uint16 mm) -> tensors (float32 metres) on ``device``.

        With ``gamma``, ``discount`` is gamma^k of each transition's ``bootstrap_steps`` k
        (n-step returns); where every k is 1 it stays None (the scalar gamma, Eq. 2 as is).
        ``weight`` is the batch's importance-sampling weights when a prioritized replay sent
        them, else None; ``index`` the insert indices it named them by.
        """
        dev = torch.device(device)
        discount = None
        k = t.bootstrap_steps
        if gamma is not None and k.size and (k.min() != 1 or k.max() != 1):
            powers = np.power(np.float64(gamma), k.astype(np.float64)).astype(np.float32)
            discount = torch.from_numpy(powers).to(dev)
        weight = None
        if t.sample_weight is not None:
            weight = torch.from_numpy(np.asarray(t.sample_weight, np.float32)).to(dev)
        mm = torch.float32

        def scans(a: np.ndarray) -> torch.Tensor:
            x = torch.from_numpy(a).to(device=dev, dtype=mm)
            return x.mul_(0.001)  # mm -> m on the device (the copy is 2 bytes/ray)

        prev = None
        if t.prev_action is not None:
            prev = torch.from_numpy(np.ascontiguousarray(t.prev_action)).to(dev, torch.int64)

        return cls(
            scans=scans(t.scans_mm),
            present=torch.from_numpy(t.present).to(dev, torch.bool),
            action=torch.from_numpy(t.action).to(dev, torch.int64),
            reward=torch.from_numpy(t.reward).to(dev, torch.float32),
            next_scans=scans(t.next_scans_mm),
            next_present=torch.from_numpy(t.next_present).to(dev, torch.bool),
            terminated=torch.from_numpy(t.terminated).to(dev, torch.bool),
            truncated=torch.from_numpy(t.truncated).to(dev, torch.bool),
            discount=discount,
            weight=weight,
            index=t.sample_index,
            demo=None if t.demo is None else torch.from_numpy(np.asarray(t.demo)).to(dev),
            can_robot=(
                None
                if t.can_robot is None
                else torch.from_numpy(np.asarray(t.can_robot, np.float32)).to(dev)
            ),
            prev_action=None if prev is None else prev[:, 0],
            next_prev_action=None if prev is None else prev[:, 1],
        )

    def to(self, device: torch.device | str) -> Batch:
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "index"}
        moved = {k: None if v is None else v.to(device) for k, v in values.items()}
        return Batch(**moved, index=self.index)  # type: ignore[arg-type]

    def corners_swapped(self, rows: torch.Tensor) -> Batch:
        """This batch with corner 1's and corner 2's scans and flags swapped on ``rows`` ((B,)
        bool), in s and s' alike: the arena's 180-degree symmetry (``learner.corner_swap_p``).
        Everything else, the can's place in the robot's frame and the previous actions
        included, is unchanged."""
        return replace(
            self,
            scans=swap_corners(self.scans, rows),
            present=swap_corners(self.present, rows),
            next_scans=swap_corners(self.next_scans, rows),
            next_present=swap_corners(self.next_present, rows),
        )

    def sensors_dropped(self, keep: torch.Tensor) -> Batch:
        """This batch with the presence flags of s and s' cleared where ``keep`` ((B, 3) bool)
        is not set: a sensor lost for the whole transition (``learner.dqn_droppath_p``)."""
        if keep.shape != self.present.shape:
            raise ValueError(
                f"sensors_dropped: keep must be {tuple(self.present.shape)}, "
                f"got {tuple(keep.shape)}"
            )
        return replace(self, present=self.present & keep, next_present=self.next_present & keep)


def swap_corners(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``x`` ((B, 3, ...) per sensor: 0 the robot's, 1 and 2 the corners') with sensors 1 and 2
    exchanged on the rows where ``rows`` ((B,) bool) is set; a new tensor, ``x`` untouched.

    A half turn about the arena's centre maps corner 1's pose onto corner 2's and back, the
    walls and the sensor housings onto themselves, and leaves the robot's own lidar and the
    can's place in the robot's frame as they were (fusionrl.arena.world.CORNER_SENSOR_POSES)."""
    if x.ndim < 2 or x.shape[1] != 3 or rows.shape != x.shape[:1]:
        raise ValueError(
            f"swap_corners: need (B, 3, ...) and (B,) rows, got {tuple(x.shape)}, "
            f"{tuple(rows.shape)}"
        )
    swapped = x[:, [0, 2, 1]]
    mask = rows.view(-1, *([1] * (x.ndim - 1)))
    return torch.where(mask, swapped, x)


@dataclass(frozen=True)
class DQNConfig:
    """Constants of the double-DQN rule (Sec. V-A)."""

    gamma: float = 0.99
    huber_delta: float = 1.0
    double: bool = True  # double Q-learning (van Hasselt): online picks a', target values it
    # the gradient norm costs one more pass over all parameters (~0.09 ms of ~4 ms here)
    grad_norm: bool = False
    # advantage learning (Bellemare et al. 2016): y - alpha (max_b Q'(s, b) - Q'(s, a)); 0: off
    advantage_alpha: float = 0.0
    # DQfD's large-margin loss on demonstrations (Hester et al. 2018): its weight (0: off) and
    # margin; see :func:`margin_loss`
    margin_weight: float = 0.0
    margin: float = 0.8
    # the privileged turn margin (:func:`turn_margin_loss`): its weight (0: off), margin, and
    # the smallest |bearing| of the can at which it applies, radians
    turn_weight: float = 0.0
    turn_margin: float = 0.8
    turn_min_rad: float = math.pi / 2

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"DQNConfig.gamma must lie in [0, 1], got {self.gamma}")
        if not self.huber_delta > 0.0:
            raise ValueError(f"DQNConfig.huber_delta must be > 0, got {self.huber_delta}")
        if self.margin_weight < 0.0 or not self.margin > 0.0:
            raise ValueError(
                f"DQNConfig: margin_weight must be >= 0 and margin > 0, got "
                f"{self.margin_weight}, {self.margin}"
            )
        if self.turn_weight < 0.0 or not self.turn_margin > 0.0:
            raise ValueError(
                f"DQNConfig: turn_weight must be >= 0 and turn_margin > 0, got "
                f"{self.turn_weight}, {self.turn_margin}"
            )
        if not 0.0 <= self.turn_min_rad <= math.pi:
            raise ValueError(f"DQNConfig.turn_min_rad must lie in [0, pi], got {self.turn_min_rad}")
        if not 0.0 <= self.advantage_alpha < 1.0:
            raise ValueError(
                f"DQNConfig.advantage_alpha must lie in [0, 1), got {self.advantage_alpha}"
            )

    @classmethod
    def from_settings(cls, learner: LearnerConfig) -> DQNConfig:
        """The rule's constants from the ``[learner]`` settings (the learner and the probe)."""
        return cls(
            gamma=learner.gamma,
            huber_delta=learner.huber_delta,
            advantage_alpha=learner.advantage_alpha,
            margin_weight=learner.demo_margin_weight,
            margin=learner.demo_margin,
            turn_weight=learner.turn_margin_weight,
            turn_margin=learner.turn_margin,
            turn_min_rad=math.radians(learner.turn_margin_min_deg),
        )


def margin_loss(
    q: torch.Tensor, action: torch.Tensor, demo: torch.Tensor, margin: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """DQfD's large-margin loss (Hester et al. 2018, Eq. 2) over a batch and dLoss/dQ(s).

    For each demonstration i (``demo[i]``), ``max_a [Q(s_i, a) + margin [a != a_i]] -
    Q(s_i, a_i)``: zero once the demonstrated action leads every other by ``margin``, else the
    shortfall; its gradient is +1 at the maximising action and -1 at the demonstrated one (they
    cancel where they agree). The loss is the sum over demonstrations divided by the batch size
    (a batch's share of demonstrations weighs it, as in DQfD's mixed minibatches)."""
    b = q.shape[0]
    penalty = torch.full_like(q, margin)
    penalty.scatter_(1, action.view(-1, 1), 0.0)
    best = (q.detach() + penalty).argmax(dim=1)
    taken = q.detach().gather(1, action.view(-1, 1)).squeeze(1)
    upper = (q.detach() + penalty).gather(1, best.view(-1, 1)).squeeze(1)
    mask = demo.to(q.dtype)
    loss = ((upper - taken) * mask).sum() / b
    grad = torch.zeros_like(q)
    grad.scatter_add_(1, best.view(-1, 1), (mask / b).view(-1, 1))
    grad.scatter_add_(1, action.view(-1, 1), (-mask / b).view(-1, 1))
    return loss, grad


def turn_margin_loss(
    q: torch.Tensor, can_robot: torch.Tensor, margin: float, min_rad: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A privileged margin between the two turns (``learner.turn_margin_weight``): where the
    simulator's view puts the can at a bearing of at least ``min_rad`` off the robot's heading
    (with the default pi/2: outside the robot lidar's 180 degrees), turning towards it
    (``rotate_ccw`` for a can on the left, ``rotate_cw`` on the right) must lead turning away
    by ``margin``: ``max(0, Q(s, away) + margin - Q(s, towards))``. It orders the two turns
    only, not a turn against the other actions, so where the policy turns it turns the short
    way, the scripted controller's way, and a turn and its inverse cannot take turns (the
    loops that end every failed start where only the corner lidars see the can). It is the
    DQfD margin with the controller's turn as the label on every state, the policy's own
    included (as DAgger labels the learner's states); the label is the sign of the can's
    bearing, which only the corner lidars can tell the network there.

    Returns (loss: the sum over the batch / its size, dLoss/dQ(s), the batch's share of rows
    with a label); rows whose view is NaN take none."""
    b = q.shape[0]
    x, y = can_robot[:, 0], can_robot[:, 1]
    bearing = torch.atan2(y, x)
    labelled = (bearing.abs() >= min_rad) & ~torch.isnan(x)
    towards = torch.where(y > 0, ROTATE_CCW, ROTATE_CW).view(-1, 1)
    away = torch.where(y > 0, ROTATE_CW, ROTATE_CCW).view(-1, 1)
    q = q.detach()
    short = (q.gather(1, away) + margin - q.gather(1, towards)).squeeze(1)
    active = (labelled & (short > 0)).to(q.dtype)
    loss = (short.clamp_min(0.0) * active).sum() / b
    grad = torch.zeros_like(q)
    grad.scatter_add_(1, away, (active / b).view(-1, 1))
    grad.scatter_add_(1, towards, (-active / b).view(-1, 1))
    return loss, grad, labelled.to(q.dtype).mean()


def pseudo_huber(error: torch.Tensor, delta: float) -> torch.Tensor:
    """delta^2 (sqrt(1 + (e/delta)^2) - 1): quadratic near 0, linear (slope delta) far out.

    Computed as e^2 / (sqrt(1 + (e/delta)^2) + 1), the same value without the cancellation
    of ``sqrt(1 + x) - 1`` in float32 for small errors.
    """
    e2 = error * error
    return e2 / (torch.sqrt(1.0 + e2 / (delta * delta)) + 1.0)


def double_dqn_target(
    q_next_online: torch.Tensor,
    q_next_target: torch.Tensor,
    reward: torch.Tensor,
    terminated: torch.Tensor,
    gamma: float,
    *,
    double: bool = True,
    discount: torch.Tensor | None = None,
) -> torch.Tensor:
    """y = r + gamma (1 - terminated) Q_target(s', argmax_a' Q_online(s', a')).

    ``discount`` (B,), if given, replaces the scalar ``gamma`` per sample (gamma^k for a
    k-step return): y = r + discount (1 - terminated) V(s'). ``truncated`` does not appear: a
    time-limit cut still bootstraps (the state had a future).
    """
    if double:
        a_next = q_next_online.argmax(dim=1, keepdim=True)
        v_next = q_next_target.gather(1, a_next).squeeze(1)
    else:
        v_next = q_next_target.max(dim=1).values
    not_done = (~terminated).to(v_next.dtype)
    if discount is not None:
        return reward + discount.to(v_next.dtype) * not_done * v_next
    return reward + gamma * not_done * v_next


def advantage_learning_target(
    y: torch.Tensor, q_target: torch.Tensor, action: torch.Tensor, alpha: float
) -> torch.Tensor:
    """Advantage learning's target: y - alpha (max_b Q'(s, b) - Q'(s, a)).

    Bellemare et al., "Increasing the action gap" (AAAI 2016): the operator keeps the optimal
    policy (the greedy action's target is y itself) and widens the gap between the best action
    and the others by a factor 1 / (1 - alpha), so that errors in the approximation flip fewer
    greedy choices. ``q_target`` is the target network's Q(s, .) of the batch's states.
    """
    q_taken = q_target.gather(1, action.view(-1, 1)).squeeze(1)
    return y - alpha * (q_target.max(dim=1).values - q_taken)


@torch.no_grad()
def pseudo_huber_td(
    q: torch.Tensor,
    action: torch.Tensor,
    y: torch.Tensor,
    delta: float,
    weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The TD loss and its gradient, by hand: (loss, Q(s, a), td, dloss/dQ).

    loss = mean_i w_i pseudo_huber(td_i), td = y - Q(s, a), w_i = 1 unless ``weight`` (the
    importance-sampling weights of prioritized replay, Schaul et al. 2016, Algorithm 1 line 12)
    is given. dL_i/dtd = w_i td / sqrt(1 + (td/delta)^2), so dloss/dQ(s, a) is minus that over
    B, and 0 for the actions not taken. Equal to ``(w * pseudo_huber(y - q.gather(...),
    delta)).mean()`` and its autograd gradient (tested).
    """
    index = action.view(-1, 1)
    q_taken = q.gather(1, index).squeeze(1)
    td = y - q_taken
    e2 = td * td
    root = (e2 * (1.0 / (delta * delta))).add_(1.0).sqrt_()
    per_sample = torch.div(e2, root + 1.0)  # delta^2 (root - 1), without cancellation
    slope = torch.div(td, root)
    if weight is not None:
        per_sample.mul_(weight)
        slope.mul_(weight)
    loss = per_sample.mean()
    slope.div_(-q.shape[0])
    grad_q = torch.zeros_like(q).scatter_(1, index, slope.unsqueeze(1))
    return loss, q_taken, td, grad_q


class _PseudoHuberTD(torch.autograd.Function):
    """:func:`pseudo_huber_td` as one autograd node (not ~10); only the loss is differentiable."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        q: torch.Tensor,
        action: torch.Tensor,
        y: torch.Tensor,
        delta: float,
        weight: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        loss, q_taken, td, grad_q = pseudo_huber_td(q, action, y, delta, weight)
        ctx.save_for_backward(grad_q)
        ctx.mark_non_differentiable(q_taken, td)
        return loss, q_taken, td

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx,
        grad_loss: torch.Tensor,
        _grad_taken: torch.Tensor,
        _grad_td: torch.Tensor,
    ) -> tuple[torch.Tensor | None, ...]:
        (grad_q,) = ctx.saved_tensors  # type: ignore[attr-defined]
        return grad_q * grad_loss, None, None, None, None


def td_loss(
    q: torch.Tensor,
    action: torch.Tensor,
    y: torch.Tensor,
    delta: float,
    weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mean pseudo-Huber loss of y - Q(s, a), weighted by ``weight`` if given, Q(s, a),
    y - Q(s, a)); the loss carries the gradient w.r.t. ``q``. Equal to
    ``(weight * pseudo_huber(y - q.gather(...), delta)).mean()``."""
    loss, q_taken, td = _PseudoHuberTD.apply(q, action, y, delta, weight)
    return loss, q_taken, td


def _prev_inputs(
    online: nn.Module, batch: Batch
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The previous actions of s and s' for a network that reads them (None, None otherwise);
    a ValueError where the network needs them and the batch carries none."""
    if not takes_prev_action(online):
        return None, None
    if batch.prev_action is None or batch.next_prev_action is None:
        raise ValueError(
            f"{getattr(online, 'architecture', 'the network')} reads the previous action, and "
            "this batch carries none: the actors must record it (learner.architecture)"
        )
    return batch.prev_action, batch.next_prev_action


def _fc1(online: nn.Module) -> nn.Linear:
    """The first fully connected layer of a Q-network of Table I (every one has it)."""
    return cast(nn.Linear, online.fc1)


class AuxLoss:
    """A privileged auxiliary loss (``learner.aux_weight``): a training-only head on the online
    network's fused features, fc1's output after its ReLU, regresses the can's bearing in the
    robot's frame, which only the simulator knows (``Batch.can_robot``, as the unit vector
    (cos, sin) of the bearing: the direction to turn, whatever the distance). Its gradient, times
    ``weight``, joins the TD loss's in the network's trunk and fc1; the head has its own Adam.
    With ``hidden`` 0 the head is linear: what it reads must then be linear in fc1's features,
    where fc2 (the Q-values) reads too. The head is not part of the network: weights files and
    exports hold Table I's network alone.

    The loss is the squared error of the unit vector, averaged over the rows that carry the
    view of the last ``batches`` minibatches (this one's and the ``batches - 1`` before it: a
    privileged target is cheap to learn from many times, and the trunk needs millions of
    samples to learn where the can is, more than 32 a step give it within the budget);
    ``aux_side_acc`` is the share of those rows whose predicted side (the sign of the sine: can
    to the left) is right.
    """

    def __init__(
        self,
        online: nn.Module,
        *,
        weight: float,
        hidden: int = 0,
        batches: int = 1,
        lr: float = 1e-3,
    ) -> None:
        fc1 = _fc1(online)
        width, device = int(fc1.out_features), fc1.weight.device
        self.weight = float(weight)
        self.head: nn.Module = (
            nn.Linear(width, 2)
            if hidden == 0
            else nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, 2))
        )
        self.head.to(device)
        self.optimizer = torch.optim.Adam(self.head.parameters(), lr=lr)
        self.batches = int(batches)
        self._recent: list[tuple[torch.Tensor, ...]] = []

    def backward(
        self, online: nn.Module, batch: Batch, tape: object = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The weighted loss's gradient: (loss and side accuracy, zeros without a view; the
        gradient at fc1's output for the tape's rows, or None). The head's gradient goes to its
        ``.grad``. With one minibatch (``batches`` 1) and a tape that keeps fc1's output
        (``PairPath.pair_fc1``), the loss reads the features of the TD loss's own forward pass
        and the caller hands the returned gradient to ``pair_backward`` (one backward pass for
        both); otherwise it runs its own forward and puts its gradient into ``online``'s
        ``.grad`` here (call it after ``optimizer.zero_grad``)."""
        zero = torch.zeros(2, device=batch.scans.device)
        self.optimizer.zero_grad(set_to_none=True)
        if batch.can_robot is None:
            return zero, None
        keep = ~torch.isnan(batch.can_robot[:, 0])
        path = cast(PairPath, online)
        shared = path.pair_fc1(tape) if self.batches == 1 and tape is not None else None
        if shared is not None:
            if not bool(keep.any()):
                return zero, None
            z = shared.detach().requires_grad_(True)
            return self._fit(self.head(z)[keep], batch.can_robot[keep]), z.grad
        prev, _next_prev = _prev_inputs(online, batch)
        if bool(keep.any()):
            rows = (batch.scans[keep], batch.present[keep], batch.can_robot[keep])
            self._recent.append(rows if prev is None else (*rows, prev[keep]))
            del self._recent[: -self.batches]
        if not self._recent:
            return zero, None
        scans, present, can, *rest = (torch.cat(parts) for parts in zip(*self._recent, strict=True))
        fc1 = _fc1(online)
        feats = cast(QNetwork, online).fc1_input(scans, present, *rest)
        z = torch.nn.functional.linear(feats, fc1.weight, fc1.bias).relu()
        return self._fit(self.head(z), can), None

    def _fit(self, pred: torch.Tensor, can: torch.Tensor) -> torch.Tensor:
        """The weighted loss of ``pred`` against the bearing of ``can`` (its gradient into
        ``.grad``); returns (loss, side accuracy)."""
        target = can / can.norm(dim=1, keepdim=True).clamp_min(1e-6)  # (cos, sin) of the bearing
        loss = torch.nn.functional.mse_loss(pred, target)
        (self.weight * loss).backward()
        with torch.no_grad():
            side = ((pred[:, 1] > 0) == (target[:, 1] > 0)).float().mean()
        return torch.stack((loss.detach(), side))

    def step(self) -> None:
        self.optimizer.step()


def dqn_update(
    online: PairPath,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    cfg: DQNConfig | None = None,
    *,
    td_abs_out: torch.Tensor | None = None,
    aux: AuxLoss | None = None,
) -> dict[str, float]:
    """One double-DQN gradient step on ``batch``; returns loss and Fig. 3's ``avg_max_q``.

    Metrics: ``loss`` (mean pseudo-Huber TD loss, importance-weighted with ``batch.weight``),
    ``avg_max_q`` (mean over the batch of max_a Q_online(s, a), before the step),
    ``avg_q_taken`` (mean Q(s, a) of the taken actions), ``avg_target`` (mean y), ``td_abs``
    (mean |y - Q(s, a)|), ``grad_norm`` (L2 norm of the gradient before the step; NaN unless
    ``cfg.grad_norm``), ``margin_loss`` (:func:`margin_loss` on the batch's demonstrations, 0
    unless ``cfg.margin_weight``; its gradient, times the weight, joins the TD loss's) and
    ``demo_share`` (the batch's share of demonstrations), ``aux_loss`` and ``aux_side_acc``
    (:class:`AuxLoss`, with ``aux``; 0 without, or on a batch without the privileged view).

    The online network is trained through its declared gradient path (every Q-network has
    it, :class:`fusionrl.models.networks.PairPath`): ``pair_forward`` gives Q(s), Q(s') and a tape,
    dLoss/dQ(s) is written down by hand (:func:`pseudo_huber_td`), and ``pair_backward`` puts
    dLoss/dparameters into ``.grad``. It equals the plain autograd step (tested, all seven).
    ``batch.discount``, if set, replaces ``cfg.gamma`` per sample. With
    ``cfg.advantage_alpha`` the target is :func:`advantage_learning_target` of it (the target
    network then runs on s and s' in one pass).

    Prioritized replay: ``batch.weight`` (importance-sampling weights) weights each sample's
    loss and gradient, and ``td_abs_out``, a (B,) tensor on the batch's device, receives each
    sample's |y - Q(s, a)| before the step, the new priorities. It is written on the device
    (no extra device->host copy here); the caller reads it when it sends priorities.
    """
    cfg = cfg or DQNConfig()
    prev, next_prev = _prev_inputs(online, batch)
    q, q_next_online, tape = online.pair_forward(
        batch.scans, batch.present, batch.next_scans, batch.next_present, prev, next_prev
    )
    with torch.no_grad():
        if cfg.advantage_alpha:
            both = () if prev is None or next_prev is None else (torch.cat((prev, next_prev)),)
            q_target_now, q_next_target = target(
                torch.cat((batch.scans, batch.next_scans)),
                torch.cat((batch.present, batch.next_present)),
                *both,
            ).split(len(batch))
        else:
            q_next_target = target(
                batch.next_scans, batch.next_present, *(() if next_prev is None else (next_prev,))
            )
        y = double_dqn_target(
            q_next_online,
            q_next_target,
            batch.reward,
            batch.terminated,
            cfg.gamma,
            double=cfg.double,
            discount=batch.discount,
        )
        if cfg.advantage_alpha:
            y = advantage_learning_target(y, q_target_now, batch.action, cfg.advantage_alpha)
    loss, q_taken, td, grad_q = pseudo_huber_td(q, batch.action, y, cfg.huber_delta, batch.weight)
    margin_stats = None  # (margin loss, demo share), only for a batch with demonstrations
    if batch.demo is not None:
        m_loss = torch.zeros((), device=q.device, dtype=q.dtype)
        if cfg.margin_weight > 0.0:
            m_loss, m_grad = margin_loss(q.detach(), batch.action, batch.demo, cfg.margin)
            grad_q = grad_q + cfg.margin_weight * m_grad
        margin_stats = torch.stack((m_loss, batch.demo.to(q.dtype).mean()))
    turn_stats = None  # (turn margin loss, labelled share), with the privileged view only
    if cfg.turn_weight > 0.0 and batch.can_robot is not None:
        t_loss, t_grad, t_share = turn_margin_loss(
            q, batch.can_robot, cfg.turn_margin, cfg.turn_min_rad
        )
        grad_q = grad_q + cfg.turn_weight * t_grad
        turn_stats = torch.stack((t_loss, t_share))
    with torch.no_grad():
        # the metrics are of the batch before the step; computed here, next to the loss's
        # small ops, they run on warm caches (after the step's 7 MB of traffic they cost 4x)
        means = torch.stack((q.detach().amax(dim=1), q_taken, y, td.abs_())).mean(dim=1)
        before_step = torch.cat((loss.detach().view(1), means))
        if td_abs_out is not None:
            td_abs_out.copy_(td)  # |td| now: abs_ above was in place

    optimizer.zero_grad(set_to_none=True)
    aux_stats, grad_fc1 = (None, None) if aux is None else aux.backward(online, batch, tape)
    if grad_fc1 is None:
        online.pair_backward(tape, grad_q)
    else:  # the aux loss's gradient rides the TD loss's backward pass
        online.pair_backward(tape, grad_q, grad_fc1)
    grad_norm = _grad_norm(optimizer) if cfg.grad_norm else torch.full((), float("nan"))
    optimizer.step()
    if aux is not None:
        aux.step()

    parts = [before_step, grad_norm.view(1).to(before_step)]
    stats = torch.cat(parts if margin_stats is None else [*parts, margin_stats]).tolist()
    if margin_stats is None:
        stats += [0.0, 0.0]  # no demonstrations: no margin loss, none of the batch
    stats += [0.0, 0.0] if aux_stats is None else aux_stats.tolist()
    stats += [0.0, 0.0] if turn_stats is None else turn_stats.tolist()
    return dict(zip(DQN_METRICS, stats, strict=True))  # one device->host sync for all


def refine_update(
    student: nn.Module,
    teacher: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    *,
    droppath: nn.Module,
    ray_dropout: nn.Module,
    huber_delta: float | None = 1.0,
) -> dict[str, float]:
    """One refinement step of Eq. 3: the student regresses the frozen teacher's Q-values.

    The teacher sees every sensor as it was recorded; the student sees the same states through
    ``droppath`` (present mask) and ``ray_dropout`` (scans). All 7 actions' Q-values are
    regressed. ``huber_delta=None`` gives the squared error the paper writes; a number gives
    the pseudo-Huber loss (default, as in the DQN phase, robust to the teacher's outliers).
    Metrics: ``loss``, ``avg_max_q`` (student), ``teacher_avg_max_q``, ``kept_remote_frac``
    (share of remote sensor slots that stayed present after DropPath).
    """
    with torch.no_grad():
        q_teacher = teacher(batch.scans, batch.present)
    present = droppath(batch.present)
    scans = ray_dropout(batch.scans)
    q = student(scans, present)
    err = q - q_teacher
    loss = (err * err).mean() if huber_delta is None else pseudo_huber(err, huber_delta).mean()

    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()

    with torch.no_grad():
        stats = torch.stack(
            (
                loss.detach(),
                q.detach().max(dim=1).values.mean(),
                q_teacher.max(dim=1).values.mean(),
                present[:, 1:].float().mean(),
            )
        ).tolist()
    return dict(zip(REFINE_METRICS, stats, strict=True))


def _grad_norm(optimizer: torch.optim.Optimizer) -> torch.Tensor:
    grads = [p.grad for g in optimizer.param_groups for p in g["params"] if p.grad is not None]
    if not grads:
        return torch.zeros(())
    norms = torch.stack([torch.linalg.vector_norm(g) for g in grads])
    return torch.linalg.vector_norm(norms)


def learning_rate(
    step: int, *, lr: float, lr_final: float | None, total_updates: int, warmup_updates: int = 0
) -> float:
    """The learning rate at update ``step`` (0-based): ``lr``, or linear from ``lr`` to
    ``lr_final``; over the first ``warmup_updates`` it rises linearly from lr / W to that.

    Why a warm-up: RMSProp's mean square starts at 0, so its first steps are up to
    1 / sqrt(1 - alpha) = 3.2 times lr in every parameter (alpha 0.9) until the mean square has
    filled (some tens of updates), and each step is about lr whatever the gradient's size. From
    random weights that is harmless; from a converged teacher (Eq. 3's student starts at
    theta*) it may throw the weights off what they knew.
    """
    if lr_final is None:
        base = lr
    else:
        frac = min(1.0, max(0.0, step / max(1, total_updates)))
        base = lr + (lr_final - lr) * frac
    if warmup_updates > 0 and step < warmup_updates:
        return base * (max(0, step) + 1) / warmup_updates
    return base


def scheduled(lr_final: float | None, warmup_updates: int) -> bool:
    """Whether the learning rate changes during the run (else it stays at ``learner.lr``)."""
    return lr_final is not None or warmup_updates > 0


def set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak step theta_bar <- theta_bar + tau (theta - theta_bar), in place.

    Where both networks' parameters live in one flat buffer (:func:`pack_parameters`; the
    target is packed here on first use) this is one ``lerp_`` over 272k floats; otherwise one
    ``lerp_`` per parameter.
    """
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"soft_update: tau must lie in (0, 1], got {tau}")
    t_flat = packed(target)
    if t_flat is None:
        t_flat = pack_parameters(target)
    o_flat = packed(online)
    if o_flat is not None and o_flat.shape == t_flat.shape:
        t_flat.lerp_(o_flat, tau)
        return
    t_params: list[torch.Tensor] = list(target.parameters())
    o_params: list[torch.Tensor] = list(online.parameters())
    if len(t_params) != len(o_params):
        raise ValueError("soft_update: target and online networks differ in their parameters")
    for t, o in zip(t_params, o_params, strict=True):
        t.lerp_(o, tau)


@torch.no_grad()
def hard_update(target: nn.Module, online: nn.Module) -> None:
    """Copy the online weights into the target (the every-N-updates schedule), in place."""
    target.load_state_dict(online.state_dict())
