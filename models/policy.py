"""A network as a policy: Q-values and greedy actions from numpy observations.

The one adapter from observations (scans (B, 3, 128) float32 metres, present (B, 3) bool) to
a network's Q-values, used by the actors (epsilon-greedy), evaluation and episode recording.
Greedy ties go to the lowest action index (``argmax``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

__all__ = ["GreedyFn", "greedy", "q_values"]

# (scans (B, 3, 128) float32, present (B, 3) bool) -> actions (B,) int64
GreedyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def q_values(
    net: torch.nn.Module, scans: np.ndarray, present: np.ndarray, *, device: str | None = None
) -> np.ndarray:
    """(B, 7) float32 Q-values of ``net`` for a batch of numpy observations, without autograd;
    the inputs go to ``device`` (default: where the network's parameters are)."""
    if device is None:
        device = str(next(net.parameters()).device)
    with torch.inference_mode():  # no autograd bookkeeping at all (measured ~5% faster)
        q = net(
            torch.as_tensor(np.ascontiguousarray(scans, dtype=np.float32), device=device),
            torch.as_tensor(np.asarray(present, dtype=bool), device=device),
        )
    return q.cpu().numpy()


def greedy(net: torch.nn.Module, *, device: str = "cpu") -> GreedyFn:
    """``fn(scans, present) -> argmax_a Q`` of ``net`` (put in eval mode on ``device``)."""
    net = net.to(device).eval()

    def act(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        return q_values(net, scans, present, device=device).argmax(axis=1).astype(np.int64)

    return act
