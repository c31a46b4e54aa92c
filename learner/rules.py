"""The learning rules as pure functions of (networks, optimiser, batch): Eq. 2 and Eq. 3.

:func:`dqn_update` is one double-DQN step (Sec. V-A: Eq. 2 with double Q-learning, pseudo-Huber
loss, RMSProp lr 1e-4, batch 32); :func:`refine_update` is one DropPath refinement step (Eq. 3).
Both return a dict of float metrics. The target network's slow update is a separate call
(:func:`soft_update` or :func:`hard_update`), so the caller picks the schedule.

Speed (``fusion bench learner``, docs/models.md): one forward of the online network on s and s'
together, no gradient graph for anything but the loss, a fused foreach RMSProp, the metrics
read back in one ``tolist()``, and an in-place ``_foreach_lerp_`` for the soft target update.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import torch
from torch import nn

if TYPE_CHECKING:
    from fusion.wire import Transitions

# RMSProp (Sec. V-A: "RMSProp with a learning rate of 0.0001"). The paper's DIANNE and TF's
# RMSProp use a decay of 0.9; torch's default alpha 0.99 averages over ~100 steps instead of
# ~10. TF adds epsilon inside the square root (1e-10 -> a floor of 1e-5 on the denominator);
# torch adds it outside, so eps=1e-5 gives about the same floor. TF1 also starts the mean
# square at 1 where torch starts it at 0, so torch's first few steps are larger (~lr/sqrt(1-a)).
RMSPROP_ALPHA = 0.9
RMSPROP_EPS = 1e-5

DQN_METRICS = ("loss", "avg_max_q", "avg_q_taken", "avg_target", "td_abs", "grad_norm")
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

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def from_transitions(cls, t: Transitions, device: torch.device | str = "cpu") -> Batch:
        """Wire batch (uint16 mm) -> tensors (float32 metres) on ``device``."""
        dev = torch.device(device)
        mm = torch.float32

        def scans(a: object) -> torch.Tensor:
            x = torch.from_numpy(a).to(device=dev, dtype=mm)  # type: ignore[arg-type]
            return x.mul_(0.001)  # mm -> m on the device (the copy is 2 bytes/ray)

        return cls(
            scans=scans(t.scans_mm),
            present=torch.from_numpy(t.present).to(dev, torch.bool),
            action=torch.from_numpy(t.action).to(dev, torch.int64),
            reward=torch.from_numpy(t.reward).to(dev, torch.float32),
            next_scans=scans(t.next_scans_mm),
            next_present=torch.from_numpy(t.next_present).to(dev, torch.bool),
            terminated=torch.from_numpy(t.terminated).to(dev, torch.bool),
            truncated=torch.from_numpy(t.truncated).to(dev, torch.bool),
        )

    def to(self, device: torch.device | str) -> Batch:
        return Batch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})


@dataclass(frozen=True)
class DQNConfig:
    """Constants of the double-DQN rule (Sec. V-A)."""

    gamma: float = 0.99
    huber_delta: float = 1.0
    double: bool = True  # double Q-learning (van Hasselt): online picks a', target values it

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"DQNConfig.gamma must lie in [0, 1], got {self.gamma}")
        if not self.huber_delta > 0.0:
            raise ValueError(f"DQNConfig.huber_delta must be > 0, got {self.huber_delta}")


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
) -> torch.Tensor:
    """y = r + gamma (1 - terminated) Q_target(s', argmax_a' Q_online(s', a')).

    ``truncated`` does not appear: a time-limit cut still bootstraps (the state had a future).
    """
    if double:
        a_next = q_next_online.argmax(dim=1, keepdim=True)
        v_next = q_next_target.gather(1, a_next).squeeze(1)
    else:
        v_next = q_next_target.max(dim=1).values
    not_done = (~terminated).to(v_next.dtype)
    return reward + gamma * not_done * v_next


def dqn_update(
    online: nn.Module,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    cfg: DQNConfig | None = None,
) -> dict[str, float]:
    """One double-DQN gradient step on ``batch``; returns loss and Fig. 3's ``avg_max_q``.

    Metrics: ``loss`` (mean pseudo-Huber TD loss), ``avg_max_q`` (mean over the batch of
    max_a Q_online(s, a), before the step), ``avg_q_taken`` (mean Q(s, a) of the taken
    actions), ``avg_target`` (mean y), ``td_abs`` (mean |y - Q(s, a)|), ``grad_norm``.
    """
    cfg = cfg or DQNConfig()
    q = online(batch.scans, batch.present)
    with torch.no_grad():
        q_next_online = online(batch.next_scans, batch.next_present)
        q_next_target = target(batch.next_scans, batch.next_present)
        y = double_dqn_target(
            q_next_online,
            q_next_target,
            batch.reward,
            batch.terminated,
            cfg.gamma,
            double=cfg.double,
        )
    q_taken = q.gather(1, batch.action.view(-1, 1)).squeeze(1)
    td = y - q_taken
    loss = pseudo_huber(td, cfg.huber_delta).mean()

    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = _grad_norm(optimizer)
    optimizer.step()

    with torch.no_grad():
        stats = torch.stack(
            (
                loss.detach(),
                q.detach().max(dim=1).values.mean(),
                q_taken.detach().mean(),
                y.mean(),
                td.detach().abs().mean(),
                grad_norm,
            )
        ).tolist()  # one device->host sync for all metrics
    return dict(zip(DQN_METRICS, stats, strict=True))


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
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak step theta_bar <- theta_bar + tau (theta - theta_bar), in place (one foreach op)."""
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"soft_update: tau must lie in (0, 1], got {tau}")
    t_params = list(target.parameters())
    o_params = list(online.parameters())
    if len(t_params) != len(o_params):
        raise ValueError("soft_update: target and online networks differ in their parameters")
    torch._foreach_lerp_(t_params, o_params, tau)


@torch.no_grad()
def hard_update(target: nn.Module, online: nn.Module) -> None:
    """Copy the online weights into the target (the every-N-updates schedule)."""
    target.load_state_dict(online.state_dict())


def make_optimizer(net: nn.Module, lr: float = 1e-4) -> torch.optim.RMSprop:
    """RMSProp of Sec. V-A (lr 1e-4), TF/DIANNE-like decay; foreach kernels (fewer ops)."""
    if not lr > 0.0:
        raise ValueError(f"make_optimizer: lr must be > 0, got {lr}")
    return torch.optim.RMSprop(
        net.parameters(), lr=lr, alpha=RMSPROP_ALPHA, eps=RMSPROP_EPS, foreach=True
    )
