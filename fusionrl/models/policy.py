"""A network as a policy: Q-values and greedy actions from numpy observations.

The one adapter from observations (scans (B, 3, 128) float32 metres, present (B, 3) bool) to
a network's Q-values, used by the actors (epsilon-greedy), evaluation and episode recording.
Greedy ties go to the lowest action index (``argmax``).

The action rule (greedy, or no-undo) is :func:`fusionrl.core.action_rule.choose`, which needs no
torch (the robot's policy node runs it without).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from fusionrl.core.action_rule import check_rule, choose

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


def greedy(net: torch.nn.Module, *, device: str = "cpu", rule: str = "greedy") -> GreedyFn:
    """``fn(scans, present) -> actions`` of ``net`` (put in eval mode on ``device``) under the
    action ``rule`` (:func:`choose`). Under ``no-undo`` the function remembers its rows' last
    actions: one function per batch of episodes that start together (as an evaluation's)."""
    check_rule(rule)
    net = net.to(device).eval()
    last: np.ndarray | None = None

    def act(scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        nonlocal last
        q = q_values(net, scans, present, device=device)
        if last is not None and len(last) != len(q):
            raise ValueError(f"batch of {len(q)} rows after {len(last)}: one function per batch")
        actions = choose(q, last, rule=rule)
        last = actions if rule != "greedy" else None
        return actions

    return act
