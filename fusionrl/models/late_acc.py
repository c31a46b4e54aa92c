"""The *Late (acc)* trunk as plain tensor functions, and its fused training pass on s and s'.

The sum of the three sensors' second convolutions is itself ONE convolution: for the present
sensors, sum_s (W2_s * h1_s + b2_s) = W * (mask . h1) + sum_s mask_s b2_s, where W (32 out,
48 in) lays the three (32, 16) kernels side by side along the input channels. So the masked
merge costs one dense 48 -> 32 convolution instead of a grouped 48 -> 96 one, a copy into
sensor-major order and a ``bmm`` (measured below, and in docs/models.md). The parameters keep
their per-sensor Conv1d layout; :func:`merged_conv2_weight` builds W on every call (7,680
floats), and autograd (or :func:`pair_backward`) maps its gradient back.

:func:`pair_forward` / :func:`pair_backward` are the learner's hot path, behind the one
declared gradient path of every network (:meth:`fusionrl.models.networks.LateAcc.pair_forward`). A
double-DQN step needs the online network on s (with gradient) and on s' (without). They share
weights, so one forward runs on the 2B rows of [s; s'], and the backward, written out by hand,
runs on the first B rows only. Autograd cannot do that: a 2B-row graph would carry 2B rows back.
On the 2-core machine of docs/models.md this saves about 0.35 ms of a 3.5 ms update.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from fusionrl.models.layout import flat

NUM_SENSORS = 3
CONV1_FILTERS = 16  # per sensor
CONV2_FILTERS = 32  # per sensor, and of the merged map
KERNEL = 5
STRIDE = (1, 2)
PADDING = (0, 2)
DILATION = (1, 1)

_conv_backward = torch.ops.aten.convolution_backward.default
_relu_backward = torch.ops.aten.threshold_backward.default


def merged_conv2_weight(weight: torch.Tensor) -> torch.Tensor:
    """Grouped conv2 weight (96, 16, 5), row 32s+o -> merged (32, 48, 1, 5), column 16s+i.

    Made in channels-last memory (o, k, 16s+i) with one copy: oneDNN would otherwise copy a
    standard-layout weight into that order on every call.
    """
    by_tap = weight.view(NUM_SENSORS, CONV2_FILTERS, CONV1_FILTERS, KERNEL).permute(1, 3, 0, 2)
    channels = NUM_SENSORS * CONV1_FILTERS
    merged = by_tap.contiguous().view(CONV2_FILTERS, KERNEL, channels)  # (o, k, 16s+i)
    return merged.permute(0, 2, 1).unsqueeze(2)  # (32, 48, 1, 5), channels-last strides


def grouped_conv2_grad(grad: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`merged_conv2_weight`, for a gradient: (32, 48, 1, 5) -> (96, 16, 5)."""
    return (
        grad.reshape(CONV2_FILTERS, NUM_SENSORS, CONV1_FILTERS, KERNEL)
        .permute(1, 0, 2, 3)
        .reshape(NUM_SENSORS * CONV2_FILTERS, CONV1_FILTERS, KERNEL)
    )


class Trunk(NamedTuple):
    """:func:`trunk`'s maps, and the two kernels in the layout the convolutions took."""

    h1: torch.Tensor  # (B, 48, 1, 64), an absent sensor's 16 channels zeroed, after ReLU
    h2: torch.Tensor  # (B, 32, 1, 32) channels-last, after the merge and its ReLU
    w1: torch.Tensor  # conv1 weight as (48, 1, 1, 5)
    w2: torch.Tensor  # merged conv2 weight (32, 48, 1, 5)


def trunk(
    x: torch.Tensor,
    mask: torch.Tensor,
    w1: torch.Tensor,
    b1: torch.Tensor,
    w2: torch.Tensor,
    b2: torch.Tensor,
) -> Trunk:
    """Both convolutions and the masked merge, from the parameters in their stored layout.

    x: (B, 3, 1, 128) channels-last scans; mask: (B, 3) float, 1 = present; w1, b1: conv1's
    (48, 1, 5) and (48,); w2, b2: the grouped conv2's (96, 16, 5) and (96,).

    An absent sensor's conv1 output is zeroed before the ReLU, so its path adds nothing to the
    merge, biases included: relu(mask * a) = mask * relu(a) for a mask of 0 or 1. The in-place
    steps are on fresh convolution outputs, which no backward needs.
    """
    w1u = w1.unsqueeze(2)
    w2m = merged_conv2_weight(w2)
    h1 = F.conv2d(x, w1u, b1, stride=STRIDE, padding=PADDING, groups=NUM_SENSORS)
    b = mask.shape[0]
    per_channel = mask[:, :, None].expand(b, NUM_SENSORS, CONV1_FILTERS)  # 16s+o -> sensor s
    h1 = h1.mul_(per_channel.reshape(b, NUM_SENSORS * CONV1_FILTERS, 1, 1)).relu_()
    h2 = F.conv2d(h1, w2m, None, stride=STRIDE, padding=PADDING)
    h2 = h2.add_((mask @ b2.view(NUM_SENSORS, CONV2_FILTERS))[:, :, None, None]).relu_()
    return Trunk(h1, h2, w1u, w2m)


class PairTape(NamedTuple):
    """What :func:`pair_backward` needs from :func:`pair_forward`: the first B rows' maps."""

    x: torch.Tensor  # (B, 3, 1, 128) channels-last input
    mask: torch.Tensor  # (B, 3)
    h1: torch.Tensor  # (B, 48, 1, 64) after mask and ReLU
    h2: torch.Tensor  # (B, 32, 1, 32) after ReLU
    z1: torch.Tensor  # (B, 256) after ReLU
    w1: torch.Tensor  # conv1 weight as (48, 1, 1, 5)
    w2: torch.Tensor  # merged conv2 weight (32, 48, 1, 5)
    fc1_w: torch.Tensor
    fc2_w: torch.Tensor


class PairGrads(NamedTuple):
    """Gradients of the eight parameters, each shaped like its parameter."""

    conv1_w: torch.Tensor
    conv1_b: torch.Tensor
    conv2_w: torch.Tensor
    conv2_b: torch.Tensor
    fc1_w: torch.Tensor
    fc1_b: torch.Tensor
    fc2_w: torch.Tensor
    fc2_b: torch.Tensor


@torch.no_grad()
def pair_forward(
    x: torch.Tensor,
    mask: torch.Tensor,
    rows: int,
    params: tuple[torch.Tensor, ...],
) -> tuple[torch.Tensor, torch.Tensor, PairTape]:
    """Q-values of the 2B rows [s; s'] in one pass: (Q(s), Q(s'), tape for Q(s)'s gradient).

    ``x`` (2B, 3, 1, 128) channels-last; ``mask`` (2B, 3) float; ``rows`` = B; ``params`` the
    eight tensors in :class:`PairGrads` order (conv2 in its grouped (96, 16, 5) layout).
    Records no autograd graph: :func:`pair_backward` is the gradient.
    """
    fc1_w, fc1_b, fc2_w, fc2_b = params[4:]
    h1, h2, w1u, w2m = trunk(x, mask, *params[:4])
    z1 = torch.addmm(fc1_b, flat(h2), fc1_w.t()).relu_()
    q = torch.addmm(fc2_b, z1, fc2_w.t())
    b = rows
    tape = PairTape(x[:b], mask[:b], h1[:b], h2[:b], z1[:b], w1u, w2m, fc1_w, fc2_w)
    return q[:b], q[b:], tape


@torch.no_grad()
def pair_backward(
    tape: PairTape, grad_q: torch.Tensor, grad_z1: torch.Tensor | None = None
) -> PairGrads:
    """The chain rule of :func:`trunk` and the fc(256) > fc(7) head, for the tape's B rows.

    ``grad_q`` (B, 7) is dLoss/dQ(s); ``grad_z1`` (B, 256), if given, a further dLoss/dz1 (a
    loss on the features). The unit tests hold the result to autograd's gradients
    of the plain forward.
    """
    x, mask, h1, h2, z1, w1u, w2m, fc1_w, fc2_w = tape
    b = x.shape[0]
    grad_q = grad_q.contiguous()
    # head: q = z1 fc2^T + b; z1 = relu(f fc1^T + b)
    g_fc2_w = grad_q.t() @ z1
    g_fc2_b = grad_q.sum(0)
    d_out = grad_q @ fc2_w
    if grad_z1 is not None:  # a loss on the features too (z1 after its ReLU)
        d_out = d_out + grad_z1
    d_z1 = _relu_backward(d_out, z1, 0.0)
    g_fc1_w = d_z1.t() @ flat(h2)
    g_fc1_b = d_z1.sum(0)
    # (B, L*C) position-major is the channels-last memory of (B, C, 1, L): a view
    d_h2 = (d_z1 @ fc1_w).view(b, 1, h2.shape[3], h2.shape[1]).permute(0, 3, 1, 2)
    d_pre2 = _relu_backward(d_h2, h2, 0.0)
    g_b2 = mask.t() @ d_pre2.sum(dim=(2, 3))  # (3, 32): sensor s's bias counts where present
    d_h1, g_w2m, _ = _conv_backward(
        d_pre2, h1, w2m, None, STRIDE, PADDING, DILATION, False, (0, 0), 1, (True, True, False)
    )
    # h1 = relu(mask * a): the gradient reaches a where h1 > 0 (an absent sensor's h1 is 0)
    d_pre1 = _relu_backward(d_h1, h1, 0.0)
    filters = w1u.shape[0]
    _, g_w1, g_b1 = _conv_backward(
        d_pre1,
        x,
        w1u,
        [filters],
        STRIDE,
        PADDING,
        DILATION,
        False,
        (0, 0),
        NUM_SENSORS,
        (False, True, True),
    )
    return PairGrads(
        g_w1.view(filters, 1, KERNEL),
        g_b1,
        grouped_conv2_grad(g_w2m),
        g_b2.reshape(-1),
        g_fc1_w,
        g_fc1_b,
        g_fc2_w,
        g_fc2_b,
    )
