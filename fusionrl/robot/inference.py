"""The policy node's network, from an ONNX file (onnxruntime, what a Jetson would run) or a
safetensors weights file (torch): one observation in, the action out.

Both take ``scans`` (1, 3, 128) float32 metres and ``present`` (1, 3) and act on argmax Q, ties
to the lowest action (as ``fusionrl.models.policy.greedy`` and ``fusion eval`` do), or under the
``no-undo`` rule (``robot.action_rule``, ``fusionrl.core.action_rule.choose``): the argmax among the
moves that do not undo the last one, the last one forgotten at :meth:`RobotPolicy.new_episode`.
The rule is ``robot.action_rule`` when the settings give one, else the one the policy file records
(a weights file's ``action_rule`` metadata, an ONNX model's ``action_rule`` metadata prop), else
greedy (``fusionrl.core.action_rule.resolve_rule``); ``rule`` and ``rule_source`` say which.

A network that reads the previous action (``late-acc-prev``; an ONNX model with the input
``prev_action``, ``fusionrl.models.export``) gets, at each call, the action the policy returned
at the call before (what the node commanded), and ``PREV_NONE`` at the first call and after
:meth:`RobotPolicy.new_episode`; ``takes_prev_action`` says so, and :meth:`RobotPolicy.describe`
too. That input is kept apart from the no-undo rule's memory (``_Rule.last``): the rule's memory
is of the moves taken, the input is the network's (here both are the action chosen last, as the
robot side is told nothing of what each move did).

Each runs on one thread: the robot's computer also runs the nodes, and on this 2-core machine
more threads only contend (measured in docs/robot.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from fusionrl.core.spec import PREV_NONE

__all__ = ["SOURCE_SETTINGS", "OnnxPolicy", "RobotPolicy", "TorchPolicy", "load_policy"]

_RULE_KEY = "action_rule"  # fusionrl.models.weights.ACTION_RULE_KEY (no torch import here)
_PREV_INPUT = "prev_action"  # fusionrl.models.export.PREV_INPUT_NAME (no torch import here)
_NEEDS_PREV_KEY = "needs_prev_action"  # fusionrl.models.export.NEEDS_PREV_KEY
SOURCE_SETTINGS = "robot.action_rule"  # the rule's source when the settings give it


class RobotPolicy(Protocol):
    kind: str
    rule: str  # the action rule it acts under
    rule_source: str  # robot.action_rule, weights (the file records it) or default (greedy)
    takes_prev_action: bool  # the network reads the previous action (its own last choice)

    def __call__(self, scans: npt.NDArray[np.float32], present: npt.NDArray[np.bool_]) -> int:
        """The action for one observation (scans (3, 128), present (3,)) under the rule."""
        ...

    def new_episode(self) -> None:
        """An episode ended: the next action follows no earlier one (the rule's memory and the
        previous action input both go)."""
        ...

    def describe(self) -> str:
        """The rule in use and where it came from, and whether the network reads the previous
        action, in words."""
        ...


class _Rule:
    """The action rule of one policy: the Q-values' argmax, or under ``no-undo`` the argmax
    among the moves that do not undo the last action taken since :meth:`new_episode`;
    ``rule`` when given (not None), else ``recorded`` (the file's), else greedy. With
    ``takes_prev_action`` it also keeps the previous action input of the network
    (:attr:`prev_action`: the action :meth:`act` returned last, ``PREV_NONE`` before the first
    and after :meth:`new_episode`), apart from the rule's memory (:attr:`last`)."""

    def __init__(
        self, rule: str | None, recorded: str | None = None, *, takes_prev_action: bool = False
    ) -> None:
        from fusionrl.core.action_rule import resolve_rule

        self.rule, self.rule_source = resolve_rule(rule, recorded, given_by=SOURCE_SETTINGS)
        from fusionrl.core.action_rule import FEEDBACK_RULES

        if self.rule in FEEDBACK_RULES:  # the robot reports no collisions or failed grips
            raise ValueError(
                f"action rule {self.rule} ({self.rule_source}) needs to know whether each move "
                "was carried out, which the robot side is not told: set robot.action_rule to "
                "no-undo or greedy"
            )
        self.last = -1  # the rule's memory: the last move taken (-1: none)
        self.takes_prev_action = takes_prev_action
        self.prev_action = PREV_NONE  # the network's input: the action returned last

    def describe(self) -> str:
        """Which rule, and where it came from, and whether the network reads the previous
        action, in words (the node logs it)."""
        from fusionrl.core.action_rule import SOURCE_WEIGHTS

        if self.rule_source == SOURCE_SETTINGS:
            text = f"action rule {self.rule} (from {SOURCE_SETTINGS})"
        elif self.rule_source == SOURCE_WEIGHTS:
            text = f"action rule {self.rule} (recorded in the policy file)"
        else:
            text = f"action rule {self.rule} (the default: the policy file records none)"
        if self.takes_prev_action:
            text += (
                "; the network reads the previous action: the action it chose at the tick "
                "before, none at the first tick and after each episode end"
            )
        return text

    def prev_input(self) -> npt.NDArray[np.int64] | None:
        """The network's (1,) previous action input, or None for a network without one."""
        if not self.takes_prev_action:
            return None
        return np.array([self.prev_action], dtype=np.int64)

    def act(self, q: npt.NDArray[np.float32]) -> int:
        from fusionrl.core.action_rule import choose

        action = int(choose(q.reshape(1, -1), np.array([self.last]), rule=self.rule)[0])
        self.last = action
        if self.takes_prev_action:
            self.prev_action = action  # what the node commands: the next call's input
        return action

    def new_episode(self) -> None:
        self.last = -1
        self.prev_action = PREV_NONE


class OnnxPolicy(_Rule):
    """An ONNX graph of ``fusionrl.models.export`` (inputs scans, present, and prev_action for a
    network that reads the previous action; output q)."""

    kind = "onnx"

    def __init__(self, path: str | Path, rule: str | None = None) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(
                str(path), opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own types on a bad file
            raise ValueError(f"{path}: not an ONNX model onnxruntime can load ({exc})") from exc
        inputs = {i.name: i.type for i in self._session.get_inputs()}
        if set(inputs) - {_PREV_INPUT} != {"scans", "present"}:
            raise ValueError(
                f"{path}: inputs {sorted(inputs)}, expected scans and present "
                f"(and {_PREV_INPUT} for a network that reads the previous action)"
            )
        takes_prev = _PREV_INPUT in inputs
        if takes_prev and inputs[_PREV_INPUT] != "tensor(int64)":
            raise ValueError(
                f"{path}: input {_PREV_INPUT} is {inputs[_PREV_INPUT]}, expected tensor(int64)"
            )
        self._float_mask = inputs["present"] == "tensor(float)"
        meta = self._session.get_modelmeta().custom_metadata_map or {}
        if meta.get(_NEEDS_PREV_KEY) == "1" and not takes_prev:
            raise ValueError(
                f"{path}: metadata {_NEEDS_PREV_KEY} says the network reads the previous "
                f"action, but the model has no {_PREV_INPUT} input to feed it"
            )
        recorded = meta.get(_RULE_KEY)
        if rule is None and recorded is not None:
            from fusionrl.core.action_rule import check_rule

            try:
                check_rule(recorded)
            except ValueError as exc:
                raise ValueError(f"{path}: metadata {_RULE_KEY}: {exc}") from None
        super().__init__(rule, recorded, takes_prev_action=takes_prev)

    def __call__(self, scans: npt.NDArray[np.float32], present: npt.NDArray[np.bool_]) -> int:
        mask: Any = present.reshape(1, -1)
        if self._float_mask:
            mask = mask.astype(np.float32)
        feed = {"scans": scans.reshape(1, *scans.shape).astype(np.float32), "present": mask}
        prev = self.prev_input()
        if prev is not None:
            feed[_PREV_INPUT] = prev
        (q,) = self._session.run(None, feed)
        return self.act(np.asarray(q[0]))


class TorchPolicy(_Rule):
    """A fusionrl weights file (``fusionrl.models.weights``), on the CPU with one thread."""

    kind = "torch"

    def __init__(self, path: str | Path, rule: str | None = None) -> None:
        import torch

        from fusionrl.models import weights
        from fusionrl.models.networks import takes_prev_action

        torch.set_num_threads(1)
        self.loaded = weights.load(path)  # WeightsError (a ValueError) names the problem
        self._net = weights.build(self.loaded)
        super().__init__(
            rule, self.loaded.action_rule, takes_prev_action=takes_prev_action(self._net)
        )

    def __call__(self, scans: npt.NDArray[np.float32], present: npt.NDArray[np.bool_]) -> int:
        from fusionrl.models.policy import q_values

        q = q_values(
            self._net,
            scans.reshape(1, *scans.shape),
            present.reshape(1, -1),
            prev_action=self.prev_input(),
        )
        return self.act(q[0])


def load_policy(path: str | Path, rule: str | None = None) -> RobotPolicy:
    """By suffix: ``.onnx`` -> onnxruntime, ``.safetensors`` -> torch; acting under ``rule``,
    or (None) the rule the file records, else greedy."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--weights {p}: no such file")
    if p.suffix == ".onnx":
        return OnnxPolicy(p, rule)
    if p.suffix == ".safetensors":
        return TorchPolicy(p, rule)
    raise ValueError(f"--weights {p}: expected a .onnx or .safetensors file")
