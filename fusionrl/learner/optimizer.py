"""The learner's RMSProp (Sec. V-A), on public torch APIs only.

:func:`make_optimizer` returns a :class:`FusedRMSprop`: a ``torch.optim.RMSprop`` (same
param groups, same per-parameter state ``step`` / ``square_avg``, so state dicts load into
either class) whose step is one call of torch's public functional fused Adam,
``torch.optim.adam.adam(..., fused=True)``, set up to compute exactly torch's RMSprop

    v <- alpha v + (1 - alpha) g^2   (v starts at 0),    p <- p - lr g / (sqrt(v) + eps).

Why that is RMSprop: with beta1 = 0 Adam's first moment is lerp(m, g, 1) = g exactly, so the
gradient tensors themselves serve as that buffer (rewritten with their own values; no third
state tensor), and its first bias correction is 1 - 0^t = 1. Its update is
p -= lr_t m / (sqrt(v) / c_t + eps_t) with c_t = sqrt(1 - alpha^t) (t counted after the
increment), so lr_t = lr / c_t and eps_t = eps / c_t give
p -= (lr / c_t) g c_t / (sqrt(v) + eps) = lr g / (sqrt(v) + eps). One fused kernel call over
all the parameters does the step: one pass over the buffers instead of RMSprop's five
elementwise passes (docs/models.md).

:meth:`FusedRMSprop.load_state_dict` also reads the flat layout of the former ``FlatRMSprop``
(checkpoint format 2: one parameter, the whole network's mean square in one tensor).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from typing import Any

import torch
from torch import nn
from torch.optim.adam import adam as functional_adam  # public: torch.optim.adam.__all__

from fusionrl.core.config import LearnerConfig

_LR: float = LearnerConfig.model_fields["lr"].default

# RMSProp (Sec. V-A: "RMSProp with a learning rate of 0.0001"). The paper's DIANNE and TF's
# RMSProp use a decay of 0.9; torch's default alpha 0.99 averages over ~100 steps instead of
# ~10. TF adds epsilon inside the square root (1e-10 -> a floor of 1e-5 on the denominator);
# torch adds it outside, so eps=1e-5 gives about the same floor. TF1 also starts the mean
# square at 1 where torch starts it at 0, so torch's first few steps are larger (~lr/sqrt(1-a)).
RMSPROP_ALPHA = 0.9
RMSPROP_EPS = 1e-5

_FLAT_ATTR = "_fusion_flat_params"
_SQUARE_AVG_FLOOR = 1e-30  # a normal float32 (> 1.2e-38); its sqrt (1e-15) is << RMSPROP_EPS
_SMALLEST_NORMAL = float(torch.finfo(torch.float32).tiny)  # 1.18e-38


@torch.no_grad()
def pack_parameters(net: nn.Module) -> torch.Tensor:
    """Move ``net``'s parameters into one contiguous buffer (values unchanged); return it.

    Every parameter becomes a view of the buffer (the Parameter objects stay the same), so a
    whole-network operation such as the soft target update is one kernel instead of one per
    tensor. Moving the network afterwards (``net.to``) undoes the packing; :func:`packed`
    notices that.
    """
    params = list(net.parameters())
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


def packed(net: nn.Module) -> torch.Tensor | None:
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


@functools.cache
def _floor_period(alpha: float) -> int:
    """Steps of pure decay (x alpha each) that keep _SQUARE_AVG_FLOOR a normal float32."""
    if alpha <= 0.0:
        return 1
    if alpha >= 1.0:
        return 1 << 30
    steps = math.log(_SMALLEST_NORMAL / _SQUARE_AVG_FLOOR) / math.log(alpha)
    return max(1, min(64, int(steps)))


class FusedRMSprop(torch.optim.RMSprop):
    """torch's RMSprop (no momentum, not centered, no weight decay) as fused Adam; see above.

    Every step updates the parameters that have a gradient, as torch's optimizers do. When all
    of them have one and their step counts agree (always, in the learner) the step is one
    fused call; otherwise each parameter takes the same RMSprop step with plain tensor ops.
    Gradients stay where autograd puts them (``zero_grad`` sets them to None).

    The mean square floor: on this CPU torch's sqrt takes ~20 us on 272k normal floats, ~360
    us on zeros and ~1 ms on subnormals (docs/models.md). Entries whose gradient stays 0 (dead
    ReLUs: a quarter of late-acc's) decay by alpha a step towards that range, so every
    :func:`_floor_period` steps (64 for alpha 0.9), on steps fixed by the step count, the mean
    square is clamped to at least 1e-30. sqrt(1e-30) = 1e-15 << eps, so the update equals
    RMSprop's to float precision, and a run resumed from a checkpoint lays the floor on the
    same steps as one that never stopped (bit-identical steps).
    """

    def __init__(
        self, params: Iterable[nn.Parameter], *, lr: float, alpha: float, eps: float
    ) -> None:
        super().__init__(list(params), lr=lr, alpha=alpha, eps=eps, foreach=False)
        if len(self.param_groups) != 1:
            raise ValueError("FusedRMSprop takes one parameter group")
        self._steps_done: int | None = None  # the common step count, mirrored on the host
        self._uneven = False  # some parameters took steps that others did not

    @staticmethod
    def _check_group(group: dict[str, Any]) -> None:
        if group["momentum"] or group["centered"] or group["weight_decay"]:
            raise ValueError("FusedRMSprop: momentum, centered and weight_decay must stay 0")
        if group["maximize"] or torch.is_tensor(group["lr"]):
            raise ValueError("FusedRMSprop: maximize and a tensor lr are not supported")

    def _state_of(self, p: torch.Tensor) -> dict[str, Any]:
        """The parameter's RMSprop state; its step count lives on p's device (fused kernel)."""
        state = self.state[p]
        if not state:
            state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
            state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        elif state["step"].device != p.device:  # torch's RMSprop keeps it on the CPU
            state["step"] = state["step"].to(p.device, torch.float32)
        return state

    def _common_steps(self, params: list[torch.Tensor]) -> int | None:
        """Steps every parameter has taken, or None if they differ (read once, then mirrored)."""
        if self._uneven:
            return None
        if self._steps_done is None:
            counts = {int(self.state[p]["step"]) if self.state[p] else 0 for p in params}
            if len(counts) != 1:
                self._uneven = True
                return None
            self._steps_done = counts.pop()
        return self._steps_done

    @torch.no_grad()
    def step(self, closure: object = None) -> None:  # type: ignore[override]
        if closure is not None:
            raise ValueError("FusedRMSprop.step takes no closure")
        group = self.param_groups[0]
        self._check_group(group)
        every = group["params"]
        params = [p for p in every if p.grad is not None]
        if not params:
            return
        done = self._common_steps(every) if len(params) == len(every) else None
        if done is None:
            self._uneven = True
            self._plain_step(group, params)
            return
        alpha, lr, eps = group["alpha"], group["lr"], group["eps"]
        states = [self._state_of(p) for p in params]
        squares = [state["square_avg"] for state in states]
        if done % _floor_period(alpha) == 0:
            for v in squares:
                v.clamp_min_(_SQUARE_AVG_FLOOR)
        grads = [p.grad for p in params]
        c = math.sqrt(1.0 - alpha ** (done + 1))  # Adam's sqrt(bias_correction2) this step
        functional_adam(
            params,
            grads,
            grads,  # as the first moment (see the module doc)
            squares,
            [],
            [state["step"] for state in states],
            fused=True,
            amsgrad=False,
            beta1=0.0,
            beta2=alpha,
            lr=lr / c,
            weight_decay=0.0,
            eps=eps / c,
            maximize=False,
        )
        self._steps_done = done + 1

    def _plain_step(self, group: dict[str, Any], params: list[torch.Tensor]) -> None:
        """The same RMSprop step with plain tensor ops, per parameter and its own step count."""
        alpha, lr, eps = group["alpha"], group["lr"], group["eps"]
        for p in params:
            grad = p.grad
            assert grad is not None
            state = self._state_of(p)
            v = state["square_avg"]
            if int(state["step"]) % _floor_period(alpha) == 0:
                v.clamp_min_(_SQUARE_AVG_FLOOR)
            state["step"] += 1
            v.mul_(alpha).addcmul_(grad, grad, value=1.0 - alpha)
            p.addcdiv_(grad, v.sqrt().add_(eps), value=-lr)

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(_from_flat_layout(state_dict, self.param_groups[0]["params"]))
        self._steps_done = None  # re-read the step counts on the next step
        self._uneven = False


def _from_flat_layout(state_dict: dict[str, Any], params: list[torch.Tensor]) -> dict[str, Any]:
    """The former FlatRMSprop's state dict (one parameter: the network's parameters laid end
    to end) as torch's RMSprop one, one entry per parameter; any other one as it is."""
    groups = state_dict["param_groups"]
    if len(groups) != 1 or len(groups[0]["params"]) != 1 or len(params) == 1:
        return state_dict
    (pid,) = groups[0]["params"]
    old = state_dict["state"].get(pid, {})
    state: dict[int, dict[str, Any]] = {}
    if old:
        square = old["square_avg"].reshape(-1)
        total = sum(p.numel() for p in params)
        if square.numel() != total:
            raise ValueError(
                f"a flat RMSprop state of {square.numel()} entries for {total} parameter entries"
            )
        offset = 0
        for i, p in enumerate(params):
            n = p.numel()
            piece = square[offset : offset + n].reshape(p.shape).clone()
            state[i] = {"step": old["step"].clone(), "square_avg": piece}
            offset += n
    group = dict(groups[0], params=list(range(len(params))))
    return {"state": state, "param_groups": [group]}


def make_optimizer(net: nn.Module, lr: float = _LR) -> FusedRMSprop:
    """RMSProp of Sec. V-A (lr 1e-4, alpha 0.9, eps 1e-5) over ``net``'s parameters.

    Packs ``net``'s parameters into one buffer first (:func:`pack_parameters`: the soft target
    update is then one ``lerp_``); build the optimizer after moving the network to its device.
    """
    if not lr > 0.0:
        raise ValueError(f"make_optimizer: lr must be > 0, got {lr}")
    if packed(net) is None:
        pack_parameters(net)
    return FusedRMSprop(net.parameters(), lr=lr, alpha=RMSPROP_ALPHA, eps=RMSPROP_EPS)
