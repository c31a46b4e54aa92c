"""The policy node's network, from an ONNX file (onnxruntime, what a Jetson would run) or a
safetensors weights file (torch): one observation in, the action out.

Both take ``scans`` (1, 3, 128) float32 metres and ``present`` (1, 3) and act on argmax Q, ties
to the lowest action (as ``fusionrl.models.policy.greedy`` and ``fusion eval`` do), or under the
``no-undo`` rule (``robot.action_rule``, ``fusionrl.core.action_rule.choose``): the argmax among the
moves that do not undo the last one, the last one forgotten at :meth:`RobotPolicy.new_episode`.
The rule is ``robot.action_rule`` when the settings give one, else the one the policy file records
(a weights file's ``action_rule`` metadata, an ONNX model's ``action_rule`` metadata prop), else
greedy (``fusionrl.core.action_rule.resolve_rule``); ``rule`` and ``rule_source`` say which. Each
runs on one thread: the robot's computer also runs the nodes, and on this 2-core machine more
threads only contend (measured in docs/robot.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

__all__ = ["SOURCE_SETTINGS", "OnnxPolicy", "RobotPolicy", "TorchPolicy", "load_policy"]

_RULE_KEY = "action_rule"  # fusionrl.models.weights.ACTION_RULE_KEY (no torch import here)
SOURCE_SETTINGS = "robot.action_rule"  # the rule's source when the settings give it


class RobotPolicy(Protocol):
    kind: str
    rule: str  # the action rule it acts under
    rule_source: str  # robot.action_rule, weights (the file records it) or default (greedy)

    def __call__(self, scans: npt.NDArray[np.float32], present: npt.NDArray[np.bool_]) -> int:
        """The action for one observation (scans (3, 128), present (3,)) under the rule."""
        ...

    def new_episode(self) -> None:
        """An episode ended: the next action follows no earlier one."""
        ...

    def describe(self) -> str:
        """The rule in use and where it came from, in words."""
        ...


class _Rule:
    """The action rule of one policy: the Q-values' argmax, or under ``no-undo`` the argmax
    among the moves that do not undo the last action taken since :meth:`new_episode`;
    ``rule`` when given (not None), else ``recorded`` (the file's), else greedy."""

    def __init__(self, rule: str | None, recorded: str | None = None) -> None:
        from fusionrl.core.action_rule import resolve_rule

        self.rule, self.rule_source = resolve_rule(rule, recorded, given_by=SOURCE_SETTINGS)
        from fusionrl.core.action_rule import FEEDBACK_RULES

        if self.rule in FEEDBACK_RULES:  # the robot reports no collisions or failed grips
            raise ValueError(
                f"action rule {self.rule} ({self.rule_source}) needs to know whether each move "
                "was carried out, which the robot side is not told: set robot.action_rule to "
                "no-undo or greedy"
            )
        self.last = -1

    def describe(self) -> str:
        """Which rule, and where it came from, in words (the node logs it)."""
        from fusionrl.core.action_rule import SOURCE_WEIGHTS

        if self.rule_source == SOURCE_SETTINGS:
            return f"action rule {self.rule} (from {SOURCE_SETTINGS})"
        if self.rule_source == SOURCE_WEIGHTS:
            return f"action rule {self.rule} (recorded in the policy file)"
        return f"action rule {self.rule} (the default: the policy file records none)"

    def act(self, q: npt.NDArray[np.float32]) -> int:
        from fusionrl.core.action_rule import choose

        action = int(choose(q.reshape(1, -1), np.array([self.last]), rule=self.rule)[0])
        self.last = action
        return action

    def new_episode(self) -> None:
        self.last = -1


class OnnxPolicy(_Rule):
    """An ONNX graph of ``fusionrl.models.export`` (inputs scans, present; output q)."""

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
        if set(inputs) != {"scans", "present"}:
            raise ValueError(f"{path}: inputs {sorted(inputs)}, expected scans and present")
        self._float_mask = inputs["present"] == "tensor(float)"
        recorded = (self._session.get_modelmeta().custom_metadata_map or {}).get(_RULE_KEY)
        if rule is None and recorded is not None:
            from fusionrl.core.action_rule import check_rule

            try:
                check_rule(recorded)
            except ValueError as exc:
                raise ValueError(f"{path}: metadata {_RULE_KEY}: {exc}") from None
        super().__init__(rule, recorded)

    def __call__(self, scans: npt.NDArray[np.float32], present: npt.NDArray[np.bool_]) -> int:
        mask: Any = present.reshape(1, -1)
        if self._float_mask:
            mask = mask.astype(np.float32)
        (q,) = self._session.run(
            None, {"scans": scans.reshape(1, *scans.shape).astype(np.float32), "present": mask}
        )
        return self.act(np.asarray(q[0]))


class TorchPolicy(_Rule):
    """A fusionrl weights file (``fusionrl.models.weights``), on the CPU with one thread."""

    kind = "torch"

    def __init__(self, path: str | Path, rule: str | None = None) -> None:
        import torch

        from fusionrl.models import weights

        torch.set_num_threads(1)
        self.loaded = weights.load(path)  # WeightsError (a ValueError) names the problem
        super().__init__(rule, self.loaded.action_rule)
        self._net = weights.build(self.loaded)

    def __call__(self, scans: npt.NDArray[np.float32], present: npt.NDArray[np.bool_]) -> int:
        from fusionrl.models.policy import q_values

        q = q_values(self._net, scans.reshape(1, *scans.shape), present.reshape(1, -1))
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
