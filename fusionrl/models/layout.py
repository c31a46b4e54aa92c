"""Memory layout shared by the networks: channels-last (B, C, 1, L) maps and their flattening.

oneDNN runs these 1-D convolutions fastest as (1, 5) 2-D kernels on channels-last tensors
(docs/models.md), so a scan enters as (B, C, 1, L) in channels-last memory, and a final map
leaves as a position-major feature vector, which is that memory read in order.
"""

from __future__ import annotations

import torch


def planes(x: torch.Tensor) -> torch.Tensor:
    """(B, C, L) -> (B, C, 1, L) in channels-last memory (one copy)."""
    return x.unsqueeze(2).contiguous(memory_format=torch.channels_last)


def flat(h: torch.Tensor) -> torch.Tensor:
    """Channels-last (B, C, 1, L) -> (B, L*C) features, position-major (index l*C + c).

    This is the memory order channels-last already has, so it is a view, not a copy; fc1's
    weight columns follow it in every network.
    """
    return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)
