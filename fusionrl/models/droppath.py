"""DropPath (Sec. IV-C) and input ray dropout (Sec. V-C) as small modules.

Both act on the *inputs* of a Q-network, never inside it, so a network is a pure function of
``(scans, present)`` and the refinement rule (Eq. 3) applies them to the student's input only.
In eval mode both are the identity.
"""

from __future__ import annotations

import torch
from torch import nn


def _check_p(name: str, p: float) -> float:
    p = float(p)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{name}: p must lie in [0, 1], got {p}")
    return p


class DropPath(nn.Module):
    """Drop each remote sensor's path with probability ``p`` by clearing its ``present`` bit.

    Sec. V-B: "a drop rate of 0.5 for the remote sensors. The front facing sensor input is never
    dropped": column 0 (the robot's own lidar) always keeps its bit. A sensor that is already
    absent stays absent. ``per_sample=True`` draws independently for every row of the batch;
    ``per_sample=False`` draws one pattern for the whole batch (what the original implementation
    did). Per sample is the default: one batch then holds all four sensor subsets at once,
    which gives a lower-variance gradient of the Eq. 3 loss.
    """

    def __init__(self, p: float = 0.5, per_sample: bool = True) -> None:
        super().__init__()
        self.p = _check_p("DropPath", p)
        self.per_sample = bool(per_sample)

    def forward(self, present: torch.Tensor) -> torch.Tensor:
        """``present`` (B, S) bool -> a new (B, S) bool mask (the input is not modified)."""
        if present.dim() != 2:
            raise ValueError(f"DropPath: present must be (B, S), got shape {tuple(present.shape)}")
        present = present.to(torch.bool)
        if not self.training or self.p == 0.0:
            return present
        rows = present.shape[0] if self.per_sample else 1
        keep = torch.rand((rows, present.shape[1]), device=present.device) >= self.p
        keep[:, 0] = True  # the robot's own sensor is wired in: never dropped (Sec. V-B)
        return present & keep

    def extra_repr(self) -> str:
        return f"p={self.p}, per_sample={self.per_sample}"


class RayDropout(nn.Module):
    """Zero each lidar ray of the input with probability ``p`` (Sec. V-C: 0.025).

    Unlike ``nn.Dropout`` the kept rays are *not* rescaled by 1/(1-p): a scan is a physical
    distance, and a dropped ray then reads exactly like a ray without an echo (0), which is what
    a real URG-04LX reports for a missing return.
    """

    def __init__(self, p: float = 0.025) -> None:
        super().__init__()
        self.p = _check_p("RayDropout", p)

    def forward(self, scans: torch.Tensor) -> torch.Tensor:
        """``scans`` (B, S, beams) float -> same shape with dropped rays set to 0."""
        if not self.training or self.p == 0.0:
            return scans
        keep = torch.rand_like(scans) >= self.p
        return scans * keep

    def extra_repr(self) -> str:
        return f"p={self.p}"
