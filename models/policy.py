"""A network as a policy: Q-values and greedy actions from numpy observations.

The one adapter from observations (scans (B, 3, 128) float32 metres, present (B, 3) bool) to
a network's Q-values, used by the actors (epsilon-greedy), evaluation and episode recording.
Greedy ties go to the lowest action index (``argmax``).

An action rule decides how Q-values become an action: ``greedy`` (the paper's argmax) or
``no-undo``: the argmax among the actions that do not undo the row's last move
(:data:`fusion.spec.UNDOES`). In this arena a move and its undo return the robot to the pose it
left, and with it (sensor noise aside) the observation, so a memoryless greedy policy that takes
them in turn repeats them for the rest of the episode: the rotate-clockwise, rotate-anticlockwise
cycle in which most failed episodes of the greedy policy end, facing away from the can where the
two turns' values nearly tie (docs/learning.md, round 8). An optimal policy of a deterministic
arena never returns to a pose it just left, so the rule removes only choices no optimal policy
makes; it costs a memory of one action per arena.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

__all__ = ["ACTION_RULES", "GreedyFn", "choose", "greedy", "q_values"]

ACTION_RULES = ("greedy", "no-undo")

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


def choose(q: np.ndarray, last: np.ndarray | None = None, *, rule: str = "greedy") -> np.ndarray:
    """(B,) int64 actions from (B, 7) Q-values under ``rule``; ``last`` (B,) the rows' previous
    actions (negative: none yet, as at an episode's start), which only ``no-undo`` reads."""
    if rule not in ACTION_RULES:
        raise ValueError(f"action rule {rule!r}: choose one of {', '.join(ACTION_RULES)}")
    q = np.asarray(q)
    if rule == "greedy" or last is None:
        return q.argmax(axis=1).astype(np.int64)
    from fusion.spec import UNDOES

    last = np.asarray(last, dtype=np.int64)
    if last.shape != (q.shape[0],):
        raise ValueError(f"last actions: need shape ({q.shape[0]},), got {last.shape}")
    undo = np.array([-1 if u is None else u for u in UNDOES], dtype=np.int64)
    banned = np.where(last >= 0, undo[np.clip(last, 0, len(undo) - 1)], -1)
    masked = np.array(q, dtype=np.float64, copy=True)
    rows = np.flatnonzero(banned >= 0)
    masked[rows, banned[rows]] = -np.inf
    return masked.argmax(axis=1).astype(np.int64)


def greedy(net: torch.nn.Module, *, device: str = "cpu", rule: str = "greedy") -> GreedyFn:
    """``fn(scans, present) -> actions`` of ``net`` (put in eval mode on ``device``) under the
    action ``rule`` (:func:`choose`). Under ``no-undo`` the function remembers its rows' last
    actions: one function per batch of episodes that start together (as an evaluation's)."""
    if rule not in ACTION_RULES:
        raise ValueError(f"action rule {rule!r}: choose one of {', '.join(ACTION_RULES)}")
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
