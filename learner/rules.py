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

import functools
import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from models.networks import PairPath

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
    # (B,) float32 bootstrap discount per sample (gamma^k for k-step returns); None: cfg.gamma
    discount: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def from_transitions(cls, t: Transitions, device: torch.device | str = "cpu") -> Batch:
        """Wire batch (uint16 mm) -> tensors (float32 metres) on ``device``."""
        dev = torch.device(device)
        mm = torch.float32

        def scans(a: np.ndarray) -> torch.Tensor:
            x = torch.from_numpy(a).to(device=dev, dtype=mm)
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
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return Batch(**{k: None if v is None else v.to(device) for k, v in values.items()})


@dataclass(frozen=True)
class DQNConfig:
    """Constants of the double-DQN rule (Sec. V-A)."""

    gamma: float = 0.99
    huber_delta: float = 1.0
    double: bool = True  # double Q-learning (van Hasselt): online picks a', target values it
    # the gradient norm costs one more pass over all parameters (~0.09 ms of ~4 ms here)
    grad_norm: bool = False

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


@torch.no_grad()
def pseudo_huber_td(
    q: torch.Tensor, action: torch.Tensor, y: torch.Tensor, delta: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The TD loss and its gradient, by hand: (loss, Q(s, a), td, dloss/dQ).

    loss = mean_i pseudo_huber(td_i), td = y - Q(s, a). dL_i/dtd = td / sqrt(1 + (td/delta)^2),
    so dloss/dQ(s, a) is minus that over B, and 0 for the actions not taken. Equal to
    ``pseudo_huber(y - q.gather(...), delta).mean()`` and its autograd gradient (tested).
    """
    index = action.view(-1, 1)
    q_taken = q.gather(1, index).squeeze(1)
    td = y - q_taken
    e2 = td * td
    root = (e2 * (1.0 / (delta * delta))).add_(1.0).sqrt_()
    loss = torch.div(e2, root + 1.0).mean()  # delta^2 (root - 1), without cancellation
    slope = torch.div(td, root).div_(-q.shape[0])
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
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        loss, q_taken, td, grad_q = pseudo_huber_td(q, action, y, delta)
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
        return grad_q * grad_loss, None, None, None


def td_loss(
    q: torch.Tensor, action: torch.Tensor, y: torch.Tensor, delta: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mean pseudo-Huber loss of y - Q(s, a), Q(s, a), y - Q(s, a)); the loss carries the
    gradient w.r.t. ``q``. Equal to ``pseudo_huber(y - q.gather(...), delta).mean()``."""
    loss, q_taken, td = _PseudoHuberTD.apply(q, action, y, delta)
    return loss, q_taken, td


def dqn_update(
    online: PairPath,
    target: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    cfg: DQNConfig | None = None,
) -> dict[str, float]:
    """One double-DQN gradient step on ``batch``; returns loss and Fig. 3's ``avg_max_q``.

    Metrics: ``loss`` (mean pseudo-Huber TD loss), ``avg_max_q`` (mean over the batch of
    max_a Q_online(s, a), before the step), ``avg_q_taken`` (mean Q(s, a) of the taken
    actions), ``avg_target`` (mean y), ``td_abs`` (mean |y - Q(s, a)|), ``grad_norm`` (L2 norm
    of the gradient before the step; NaN unless ``cfg.grad_norm``).

    The online network is trained through its declared gradient path (every Q-network has
    it, :class:`models.networks.PairPath`): ``pair_forward`` gives Q(s), Q(s') and a tape,
    dLoss/dQ(s) is written down by hand (:func:`pseudo_huber_td`), and ``pair_backward`` puts
    dLoss/dparameters into ``.grad``. It equals the plain autograd step (tested, all seven).
    ``batch.discount``, if set, replaces ``cfg.gamma`` per sample.
    """
    cfg = cfg or DQNConfig()
    q, q_next_online, tape = online.pair_forward(
        batch.scans, batch.present, batch.next_scans, batch.next_present
    )
    with torch.no_grad():
        q_next_target = target(batch.next_scans, batch.next_present)
        y = double_dqn_target(
            q_next_online,
            q_next_target,
            batch.reward,
            batch.terminated,
            cfg.gamma,
            double=cfg.double,
            discount=batch.discount,
        )
    loss, q_taken, td, grad_q = pseudo_huber_td(q, batch.action, y, cfg.huber_delta)
    with torch.no_grad():
        # the metrics are of the batch before the step; computed here, next to the loss's
        # small ops, they run on warm caches (after the step's 7 MB of traffic they cost 4x)
        means = torch.stack((q.detach().amax(dim=1), q_taken, y, td.abs_())).mean(dim=1)
        before_step = torch.cat((loss.detach().view(1), means))

    optimizer.zero_grad(set_to_none=True)
    online.pair_backward(tape, grad_q)
    grad_norm = _grad_norm(optimizer) if cfg.grad_norm else torch.full((), float("nan"))
    optimizer.step()

    stats = torch.cat((before_step, grad_norm.view(1).to(before_step))).tolist()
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
    if isinstance(optimizer, FlatRMSprop):
        grads = optimizer.gradients()
    else:
        grads = [p.grad for g in optimizer.param_groups for p in g["params"] if p.grad is not None]
    if not grads:
        return torch.zeros(())
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak step theta_bar <- theta_bar + tau (theta - theta_bar), in place.

    Where both networks' parameters live in one flat buffer (:func:`pack_parameters`; the
    target is packed here on first use) this is one ``lerp_`` over 272k floats; otherwise one
    ``_foreach_lerp_`` over the parameter list.
    """
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"soft_update: tau must lie in (0, 1], got {tau}")
    t_flat = _packed(target)
    if t_flat is None:
        t_flat = pack_parameters(target)
    o_flat = _packed(online)
    if o_flat is not None and o_flat.shape == t_flat.shape:
        t_flat.lerp_(o_flat, tau)
        return
    t_params: list[torch.Tensor] = list(target.parameters())
    o_params: list[torch.Tensor] = list(online.parameters())
    if len(t_params) != len(o_params):
        raise ValueError("soft_update: target and online networks differ in their parameters")
    torch._foreach_lerp_(t_params, o_params, tau)


@torch.no_grad()
def hard_update(target: nn.Module, online: nn.Module) -> None:
    """Copy the online weights into the target (the every-N-updates schedule), in place."""
    target.load_state_dict(online.state_dict())


_FLAT_ATTR = "_fusion_flat_params"
_SQUARE_AVG_FLOOR = 1e-30  # a normal float32 (> 1.2e-38); its sqrt (1e-15) is << RMSPROP_EPS
_SMALLEST_NORMAL = float(torch.finfo(torch.float32).tiny)  # 1.18e-38


@torch.no_grad()
def pack_parameters(net: nn.Module) -> torch.Tensor:
    """Move ``net``'s parameters into one contiguous buffer (values unchanged); return it.

    Every parameter becomes a view of the buffer, so a whole-network operation (optimiser
    step, soft update, zeroing, gradient norm) is one kernel instead of one per tensor: on a
    2-core CPU that saves ~0.5 ms of a ~3 ms update (docs/models.md). Moving the network
    afterwards (``net.to``) undoes the packing; :func:`_packed` notices that.
    """
    params = [p for p in net.parameters()]
    if not params:
        raise ValueError("pack_parameters: the network has no parameters")
    first = params[0]
    flat = torch.empty(sum(p.numel() for p in params), dtype=first.dtype, device=first.device)
    offset = 0
    for p in params:
        n = p.numel()
        flat[offset : offset + n].copy_(p.reshape(-1))
        p.data = flat[offset : offset + n].view_as(p)
        offset += n
    setattr(net, _FLAT_ATTR, flat)
    return flat


def _packed(net: nn.Module) -> torch.Tensor | None:
    """The flat buffer of a packed network, or None if it was never packed or was moved."""
    flat = getattr(net, _FLAT_ATTR, None)
    if flat is None:
        return None
    params = list(net.parameters())
    first, last = params[0], params[-1]
    end = flat.data_ptr() + (flat.numel() - last.numel()) * flat.element_size()
    if first.data_ptr() != flat.data_ptr() or last.data_ptr() != end:
        return None
    return flat


class FlatRMSprop(torch.optim.RMSprop):
    """``torch.optim.RMSprop`` whose parameter and state are ONE flat tensor per network.

    Made by :func:`make_optimizer`. The network's parameters are views of one flat buffer
    (:func:`pack_parameters`), and so are the views of the mean square passed to the kernel:
    a step is one call of torch's fused Adam kernel over the parameter list, set up to compute
    RMSprop exactly (about 0.1 ms for 272k floats here, against about 0.6 ms for ~45 small
    kernels). Gradients stay where autograd puts them: :meth:`zero_grad` sets them to None,
    so a backward hands over its fresh gradient tensors instead of adding them into zeros.
    The state dict has torch's RMSprop layout (one parameter), so checkpoints load into either
    class. Momentum, centering and weight decay are not supported.
    """

    def __init__(self, net: nn.Module, *, lr: float, alpha: float, eps: float) -> None:
        flat = _packed(net)
        if flat is None:
            flat = pack_parameters(net)
        self._params = list(net.parameters())
        self._flat = nn.Parameter(flat)  # shares flat's storage: the parameter torch sees
        self._host_step: int | None = None  # state["step"] mirrored on the host
        self._views_of: torch.Tensor | None = None  # the square_avg that _views slice
        self._views: list[torch.Tensor] = []
        super().__init__([self._flat], lr=lr, alpha=alpha, eps=eps, foreach=False)

    def gradients(self) -> list[torch.Tensor]:
        """The parameters' gradients (None ones left out), in parameter order."""
        return [p.grad for p in self._params if p.grad is not None]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self._params:
            if set_to_none or p.grad is None:
                p.grad = None
            else:
                p.grad.zero_()

    def _check(self) -> None:
        if self._params[0].data_ptr() != self._flat.data_ptr():
            raise RuntimeError(
                "FlatRMSprop: the network's parameters moved after make_optimizer "
                "(net.to(...) or load_state_dict(assign=True)); make the optimizer afterwards"
            )
        group = self.param_groups[0]
        if group["momentum"] or group["centered"] or group["weight_decay"]:
            raise ValueError("FlatRMSprop: momentum, centered and weight_decay must stay 0")

    def _square_views(self, square_avg: torch.Tensor) -> list[torch.Tensor]:
        """Per-parameter views of square_avg, cached per square_avg tensor."""
        if self._views_of is not square_avg:
            views: list[torch.Tensor] = []
            offset = 0
            for p in self._params:
                n = p.numel()
                views.append(square_avg[offset : offset + n].view_as(p))
                offset += n
            self._views, self._views_of = views, square_avg
        return self._views

    @torch.no_grad()
    def step(self, closure: object = None) -> None:  # type: ignore[override]
        if closure is not None:
            raise ValueError("FlatRMSprop.step takes no closure")
        self._check()
        group = self.param_groups[0]
        state = self.state[self._flat]
        if not state:
            state["step"] = torch.zeros((), dtype=torch.float32)
            state["square_avg"] = torch.zeros_like(self._flat)
        if state["step"].device != self._flat.device:
            # the fused kernel reads the step count on the parameters' device (CUDA); torch's
            # RMSprop keeps it on the CPU, and a loaded state dict brings it there
            state["step"] = state["step"].to(self._flat.device, torch.float32)
        sq = state["square_avg"]
        params: list[torch.Tensor] = []
        grads: list[torch.Tensor] = []
        squares: list[torch.Tensor] = []
        for param, v in zip(self._params, self._square_views(sq), strict=True):
            if param.grad is not None:  # torch's optimizers skip a parameter without gradient
                params.append(param)
                grads.append(param.grad)
                squares.append(v)
        if not params:
            return
        alpha, lr, eps = group["alpha"], group["lr"], group["eps"]
        if self._host_step is None:  # first step, or state loaded: read the count once
            self._host_step = int(state["step"])
        # The floor keeps square_avg away from exact zeros and subnormals: on this CPU
        # (measured, 272k floats) torch's sqrt takes ~20 us on normal values but ~360 us on
        # zeros and ~1 ms on subnormals, and a multiply on subnormals ~650 us instead of 20.
        # Parameters whose gradient stays 0 (dead ReLUs: a quarter of late-acc's) decay by
        # alpha each step towards that range. sqrt(1e-30) = 1e-15 << eps, so the update equals
        # torch's RMSprop to float precision. A floored value stays a normal float for
        # _floor_period(alpha) steps of pure decay, so the floor is laid that often, on steps
        # fixed by the step count: a run resumed from a checkpoint lays it on the same steps
        # as one that never stopped, and takes bit-identical steps.
        if self._host_step % _floor_period(alpha) == 0:
            sq.clamp_min_(_SQUARE_AVG_FLOOR)
        self._host_step += 1
        state["step"] += 1
        # RMSprop as torch's fused Adam kernel (one pass over the buffers instead of five):
        # with beta1 = 0 its first moment is lerp(m, g, 1) = g exactly, so the gradient
        # itself serves as that buffer (rewritten with its own values), and its bias
        # correction is 1. It divides sqrt(v) by c = sqrt(1 - alpha^t), so lr / c and eps / c
        # give exactly RMSprop's p -= lr g / (sqrt(v) + eps), v = alpha v + (1 - alpha) g^2.
        c = math.sqrt(1.0 - alpha**self._host_step)
        torch._fused_adam_(
            params,
            grads,
            grads,  # as the first moment (see above)
            squares,
            [],
            [state["step"]] * len(params),
            lr=lr / c,
            beta1=0.0,
            beta2=alpha,
            weight_decay=0.0,
            eps=eps / c,
            amsgrad=False,
            maximize=False,
        )

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        self._host_step = None  # re-read the step count on the next step


@functools.cache
def _floor_period(alpha: float) -> int:
    """Steps of pure decay (x alpha each) that keep _SQUARE_AVG_FLOOR a normal float32."""
    if alpha <= 0.0:
        return 1
    if alpha >= 1.0:
        return 1 << 30
    steps = math.log(_SMALLEST_NORMAL / _SQUARE_AVG_FLOOR) / math.log(alpha)
    return max(1, min(64, int(steps)))


def make_optimizer(net: nn.Module, lr: float = 1e-4) -> torch.optim.RMSprop:
    """RMSProp of Sec. V-A (lr 1e-4, TF/DIANNE-like decay) as a :class:`FlatRMSprop`.

    Packs ``net``'s parameters into one buffer first (:func:`pack_parameters`); build the
    optimizer after moving the network to its device.
    """
    if not lr > 0.0:
        raise ValueError(f"make_optimizer: lr must be > 0, got {lr}")
    return FlatRMSprop(net, lr=lr, alpha=RMSPROP_ALPHA, eps=RMSPROP_EPS)
