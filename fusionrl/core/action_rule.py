"""How Q-values become an action: the action rule, without torch (the robot side runs it too).

An action rule decides how Q-values become an action: ``greedy`` (the paper's argmax),
``no-undo``: the argmax among the actions that do not undo the row's last action
(:data:`fusionrl.core.spec.UNDOES`), or ``no-loop``: the argmax among the actions that neither
undo the row's last move *carried out* nor repeat a move the arena just blocked or a grip that
just failed (either leaves the pose, and the observation, unchanged, so the same argmax would
repeat it for the rest of the episode: nearly every failure left under ``no-undo``,
docs/learning.md). ``no-loop`` needs to be told what happened to each action
(:data:`FEEDBACK_RULES`). In this arena a move and its undo return the robot to the pose
it left, and with it (sensor noise aside) the observation, so a memoryless greedy policy that takes
them in turn repeats them for the rest of the episode: the rotate-clockwise, rotate-anticlockwise
cycle in which most failed episodes of the greedy policy end, facing away from the can where the
two turns' values nearly tie (docs/learning.md). An optimal policy of a deterministic
arena never returns to a pose it just left, so the rule removes only choices no optimal policy
makes; it costs a memory of one action per arena.

Weights may record the rule they ship with (``action_rule`` in their metadata,
``fusionrl.models.weights``; the ONNX model's ``metadata_props``): :func:`resolve_rule` picks the
rule a policy acts under, the one given (``fusion eval --rule``, ``robot.action_rule``) over
the recorded one over ``greedy``, and says where it came from.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from fusionrl.core.spec import UNDOES

__all__ = [
    "ACTION_RULES",
    "DEFAULT_RULE",
    "SOURCE_DEFAULT",
    "SOURCE_WEIGHTS",
    "FEEDBACK_RULES",
    "ActionRule",
    "check_rule",
    "choose",
    "resolve_rule",
]

ActionRule = Literal["greedy", "no-undo", "no-loop"]
ACTION_RULES: tuple[ActionRule, ...] = get_args(ActionRule)
# rules that must know, after each action, whether the arena carried it out
FEEDBACK_RULES: tuple[str, ...] = ("no-loop",)
DEFAULT_RULE: ActionRule = "greedy"  # the paper's; what weights that record no rule act under
SOURCE_WEIGHTS = "weights"  # resolve_rule: the rule the weights record
SOURCE_DEFAULT = "default"  # resolve_rule: none given, none recorded: greedy


def check_rule(rule: str) -> str:
    """``rule`` if it is one of :data:`ACTION_RULES`, else a ValueError naming the choices."""
    if rule not in ACTION_RULES:
        raise ValueError(f"action rule {rule!r}: choose one of {', '.join(ACTION_RULES)}")
    return rule


def resolve_rule(
    given: str | None, recorded: str | None, *, given_by: str = "command line"
) -> tuple[str, str]:
    """The rule a policy acts under and where it came from: ``given`` (not None: said by the
    caller, the source ``given_by``), else ``recorded`` (the rule its weights record, source
    :data:`SOURCE_WEIGHTS`), else :data:`DEFAULT_RULE` (source :data:`SOURCE_DEFAULT`).
    A rule that is not one of :data:`ACTION_RULES` raises ValueError naming the choices."""
    if given is not None:
        return check_rule(given), given_by
    if recorded is not None:
        return check_rule(recorded), SOURCE_WEIGHTS
    return DEFAULT_RULE, SOURCE_DEFAULT


def choose(
    q: np.ndarray,
    last: np.ndarray | None = None,
    *,
    rule: str = "greedy",
    blocked: np.ndarray | None = None,
) -> np.ndarray:
    """(B,) int64 actions from (B, 7) Q-values under ``rule``; ``last`` (B,) the rows' previous
    actions (negative: none yet, as at an episode's start), which ``no-undo`` reads; under
    ``no-loop`` ``last`` is each row's last move carried out and ``blocked`` (B,) the action
    the arena just refused (a blocked move, a failed grip; negative: none), both banned."""
    check_rule(rule)
    q = np.asarray(q)
    if rule == "greedy" or last is None:
        return q.argmax(axis=1).astype(np.int64)
    last = np.asarray(last, dtype=np.int64)
    if last.shape != (q.shape[0],):
        raise ValueError(f"last actions: need shape ({q.shape[0]},), got {last.shape}")
    undo = np.array([-1 if u is None else u for u in UNDOES], dtype=np.int64)
    banned = np.where(last >= 0, undo[np.clip(last, 0, len(undo) - 1)], -1)
    masked = np.array(q, dtype=np.float64, copy=True)
    rows = np.flatnonzero(banned >= 0)
    masked[rows, banned[rows]] = -np.inf
    if rule in FEEDBACK_RULES and blocked is not None:
        blocked = np.asarray(blocked, dtype=np.int64)
        if blocked.shape != (q.shape[0],):
            raise ValueError(f"blocked actions: need shape ({q.shape[0]},), got {blocked.shape}")
        rows = np.flatnonzero(blocked >= 0)
        masked[rows, blocked[rows]] = -np.inf
    return masked.argmax(axis=1).astype(np.int64)
