"""ONNX export of any network, with the ``present`` mask as a graph input.

A Table I network's graph has two inputs (:data:`INPUT_NAMES`) and one output, all with a
dynamic batch dimension ``batch``:

    scans    float32 (batch, 3, 128)  ranges in metres
    present  bool    (batch, 3)       (``present_dtype="float"``: float32 0/1, > 0.5 is present)
    q        float32 (batch, 7)       Q-values, ``fusionrl.core.wire`` action order

A network that reads the previous action (``late-acc-prev``,
``fusionrl.models.networks.takes_prev_action``) has a third input after those two,
:data:`PREV_INPUT_NAME`:

    prev_action  int64 (batch,)  the action of the step before, 0..6, or 7
                                 (``fusionrl.core.spec.PREV_NONE``) at an episode's first step

:func:`input_names` gives a network's input names in order. Such a model's ``metadata_props``
also carry :data:`NEEDS_PREV_KEY` = ``"1"`` (``needs_prev_action``), so that a runtime can tell
without looking at the inputs; a Table I model has no such key. The graph does not check the
range, where torch raises: ONNX's OneHot makes a value above 7 all zeros and counts a negative
one from the end (-1 reads as 7), so a runtime must feed 0..7 itself.

With ``action_rule`` (``fusion export`` passes the weights' own, when they record one:
``fusionrl.models.weights``) the model's ``metadata_props`` carry it under the key ``action_rule``,
where the robot's policy node reads it (onnxruntime's ``custom_metadata_map``).

It uses torch's TorchScript-based exporter (``dynamo=False``): the dynamo exporter needs
``onnxscript`` rewrites and is slower for no gain on these small static graphs; the legacy one
works offline with torch 2.13 and gives a graph onnxruntime matches within 1e-5 (the test).
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from fusionrl.core.action_rule import check_rule
from fusionrl.core.spec import PREV_NONE
from fusionrl.models.networks import NUM_BEAMS, NUM_SENSORS, takes_prev_action
from fusionrl.models.weights import ACTION_RULE_KEY

OPSET = 17
INPUT_NAMES = ("scans", "present")  # a Table I network's inputs
PREV_INPUT_NAME = "prev_action"  # the third input of a network that reads the previous action
OUTPUT_NAMES = ("q",)
NEEDS_PREV_KEY = "needs_prev_action"  # metadata_props: "1" where the model has PREV_INPUT_NAME


def input_names(net: nn.Module) -> tuple[str, ...]:
    """The ONNX inputs of ``net``'s export, in order: :data:`INPUT_NAMES`, then
    :data:`PREV_INPUT_NAME` for a network that reads the previous action."""
    return (*INPUT_NAMES, PREV_INPUT_NAME) if takes_prev_action(net) else INPUT_NAMES


class _FloatMask(nn.Module):
    """Wraps a network so the exported ``present`` input is float32 (for runtimes without bool);
    the previous action, where the network reads one, goes through unchanged."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, scans: torch.Tensor, present: torch.Tensor, prev_action: torch.Tensor | None = None
    ) -> torch.Tensor:
        if prev_action is None:
            return self.net(scans, present > 0.5)
        return self.net(scans, present > 0.5, prev_action)


def export_onnx(
    net: nn.Module,
    out: str | Path | None = None,
    *,
    present_dtype: Literal["bool", "float"] = "bool",
    opset: int = OPSET,
    action_rule: str | None = None,
) -> bytes:
    """Export ``net`` (eval mode) to ONNX; write it to ``out`` if given; return the bytes.
    ``action_rule`` (one of ``fusionrl.core.action_rule.ACTION_RULES``; None: none) goes into
    the model's ``metadata_props`` as ``action_rule``. A network that reads the previous action
    gets the input ``prev_action`` and the metadata prop ``needs_prev_action`` = ``"1"``."""
    if present_dtype not in ("bool", "float"):
        raise ValueError(f"present_dtype must be 'bool' or 'float', got {present_dtype!r}")
    if action_rule is not None:
        check_rule(action_rule)
    was_training = net.training
    net.eval()
    module: nn.Module = _FloatMask(net) if present_dtype == "float" else net
    scans = torch.rand(2, NUM_SENSORS, NUM_BEAMS)
    present = torch.ones(2, NUM_SENSORS, dtype=torch.bool)
    example: tuple[torch.Tensor, ...] = (
        scans,
        present.float() if present_dtype == "float" else present,
    )
    names = input_names(net)
    if PREV_INPUT_NAME in names:
        example += (torch.tensor([PREV_NONE, 0], dtype=torch.int64),)
    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            # the input-shape checks in forward() are constant under tracing: that is intended
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            torch.onnx.export(
                module,
                example,
                buf,  # type: ignore[arg-type]  # a file object works: the bytes go to it
                input_names=list(names),
                output_names=list(OUTPUT_NAMES),
                dynamic_axes={name: {0: "batch"} for name in (*names, *OUTPUT_NAMES)},
                opset_version=opset,
                dynamo=False,
            )
    finally:
        net.train(was_training)
    data = buf.getvalue()
    props = {} if action_rule is None else {ACTION_RULE_KEY: action_rule}
    if PREV_INPUT_NAME in names:
        props[NEEDS_PREV_KEY] = "1"
    if props:
        data = with_metadata(data, props)
    if out is not None:
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return data


def with_metadata(data: bytes, props: dict[str, str]) -> bytes:
    """ONNX model bytes with ``props`` in its ``metadata_props`` (a key already there is
    replaced; the graph is untouched)."""
    import onnx

    model = onnx.load_model_from_string(data)
    kept = [(p.key, p.value) for p in model.metadata_props if p.key not in props]
    del model.metadata_props[:]
    for key, value in [*kept, *props.items()]:
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    return bytes(model.SerializeToString())


def metadata(data: bytes) -> dict[str, str]:
    """An ONNX model's ``metadata_props`` as a dict."""
    import onnx

    return {p.key: p.value for p in onnx.load_model_from_string(data).metadata_props}
