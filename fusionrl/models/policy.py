"""A network as a policy: Q-values and greedy actions from numpy observations.

The one adapter from observations (scans (B, 3, 128) float32 metres, present (B, 3) bool) to
a network's Q-values, used by the actors (epsilon-greedy), evaluation and episode recording.
Greedy ties go to the lowest action index (``argmax``). A network that reads the previous action
(``late-acc-prev``) gets it too: (B,) ints, ``PREV_NONE`` at an episode's first state;
:class:`GreedyPolicy` feeds each row its own choice of the step before.

The action rule (greedy, no-undo or no-loop) is :func:`fusionrl.core.action_rule.choose`, which
needs no torch (the robot's policy node runs it without).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from fusionrl.core.action_rule import FEEDBACK_RULES, check_rule, choose
from fusionrl.core.spec import ACTIONS, PREV_NONE
from fusionrl.models.networks import takes_prev_action

__all__ = ["GreedyFn", "GreedyPolicy", "greedy", "q_values", "takes_prev_action"]

GRIP = ACTIONS.index("grip")

# (scans (B, 3, 128) float32, present (B, 3) bool) -> actions (B,) int64
GreedyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def q_values(
    net: torch.nn.Module,
    scans: np.ndarray,
    present: np.ndarray,
    *,
    prev_action: np.ndarray | None = None,
    device: str | None = None,
) -> np.ndarray:
    """(B, 7) float32 Q-values of ``net`` for a batch of numpy observations, without autograd;
    the inputs go to ``device`` (default: where the network's parameters are). ``prev_action``
    (B,) ints 0..7: the previous actions, for a network that reads them (and only for one)."""
    if device is None:
        device = str(next(net.parameters()).device)
    extra: tuple[torch.Tensor, ...] = ()
    if prev_action is not None:
        extra = (torch.as_tensor(np.asarray(prev_action, dtype=np.int64), device=device),)
    with torch.inference_mode():  # no autograd bookkeeping at all (measured ~5% faster)
        q = net(
            torch.as_tensor(np.ascontiguousarray(scans, dtype=np.float32), device=device),
            torch.as_tensor(np.asarray(present, dtype=bool), device=device),
            *extra,
        )
    return q.cpu().numpy()


def greedy(net: torch.nn.Module, *, device: str = "cpu", rule: str = "greedy") -> GreedyPolicy:
    """``fn(scans, present) -> actions`` of ``net`` (put in eval mode on ``device``) under the
    action ``rule`` (:func:`choose`). Under ``no-undo`` and ``no-loop`` the function remembers
    its rows' last actions: one function per batch of episodes that start together (as an
    evaluation's). Under ``no-loop`` the roll-out tells it what the arena did with each action,
    ``fn.feedback(collision, success)`` after every step (:class:`GreedyPolicy`). A network that
    reads the previous action gets each row's own choice of the step before (none at the
    first)."""
    check_rule(rule)
    return GreedyPolicy(net.to(device).eval(), device=device, rule=rule)


class GreedyPolicy:
    """:func:`greedy`'s function: a network under an action rule, with the memory it needs."""

    def __init__(self, net: torch.nn.Module, *, device: str, rule: str) -> None:
        self.net, self.device, self.rule = net, device, rule
        self.needs_feedback = rule in FEEDBACK_RULES
        self._chosen: np.ndarray | None = None  # the rows' last actions
        self._moved: np.ndarray | None = None  # no-loop: the rows' last moves carried out
        self._refused: np.ndarray | None = None  # no-loop: the action just refused, or -1
        self.takes_prev = takes_prev_action(net)
        self._prev: np.ndarray | None = None  # the rows' actions of the step before (prev input)

    def __call__(self, scans: np.ndarray, present: np.ndarray) -> np.ndarray:
        prev = None
        if self.takes_prev:
            prev = np.full(len(scans), PREV_NONE) if self._prev is None else self._prev
            if len(prev) != len(scans):
                raise ValueError(
                    f"batch of {len(scans)} rows after {len(prev)}: one function per batch"
                )
        q = q_values(self.net, scans, present, prev_action=prev, device=self.device)
        if self._chosen is not None and len(self._chosen) != len(q):
            raise ValueError(
                f"batch of {len(q)} rows after {len(self._chosen)}: one function per batch"
            )
        if self.needs_feedback:
            actions = choose(q, self._moved, rule=self.rule, blocked=self._refused)
        else:
            actions = choose(q, self._chosen, rule=self.rule)
        self._chosen = actions if self.rule != "greedy" else None
        if self.takes_prev:
            self._prev = np.asarray(actions, dtype=np.int64)
        return actions

    def feedback(self, collision: np.ndarray, success: np.ndarray) -> None:
        """What the arena did with the last actions: (B,) bool each, the move blocked, the
        grip succeeded. Only ``no-loop`` reads it."""
        if not self.needs_feedback or self._chosen is None:
            return
        chosen = self._chosen
        refused = np.asarray(collision, dtype=bool) | (
            (chosen == GRIP) & ~np.asarray(success, dtype=bool)
        )
        moved = ~refused & (chosen != GRIP)
        before = np.full(len(chosen), -1) if self._moved is None else self._moved
        self._moved = np.where(moved, chosen, before)
        self._refused = np.where(refused, chosen, -1)
