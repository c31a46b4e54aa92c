"""ONNX export: onnxruntime gives the same Q-values as torch within 1e-5, for every network; a
network that reads the previous action gets a third input, prev_action, and says so in the
model's metadata."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import onnxruntime as ort
import pytest
import torch

from fusionrl.core.spec import PREV_NONE
from fusionrl.models import ARCHITECTURES, make_q_network
from fusionrl.models.export import (
    INPUT_NAMES,
    NEEDS_PREV_KEY,
    PREV_INPUT_NAME,
    export_onnx,
    input_names,
    metadata,
)


def _session(data: bytes) -> object:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])


def _inputs(b: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(b)
    scans = (rng.random((b, 3, 128)) * 5.6).astype(np.float32)
    present = rng.random((b, 3)) > 0.3
    present[0] = [True, False, False]
    return scans, present


@pytest.mark.parametrize("name", ARCHITECTURES)
def test_onnxruntime_matches_torch(name: str) -> None:
    net = make_q_network(name, seed=0).eval()
    data = export_onnx(net)
    sess = _session(data)
    # a Table I network: the two inputs as before, and no previous-action flag
    assert tuple(i.name for i in sess.get_inputs()) == INPUT_NAMES == input_names(net)
    assert NEEDS_PREV_KEY not in metadata(data)
    for b in (1, 7, 64):  # dynamic batch
        scans, present = _inputs(b)
        (q,) = sess.run(None, {"scans": scans, "present": present})
        with torch.no_grad():
            expected = net(torch.from_numpy(scans), torch.from_numpy(present)).numpy()
        assert q.shape == (b, 7)
        np.testing.assert_allclose(q, expected, rtol=0, atol=1e-5)


def test_float_present_input(tmp_path: Path) -> None:
    net = make_q_network("late-acc", seed=1).eval()
    out = tmp_path / "late-acc.onnx"
    export_onnx(net, out, present_dtype="float")
    sess = _session(out.read_bytes())
    inputs = {i.name: i.type for i in sess.get_inputs()}
    assert inputs == {"scans": "tensor(float)", "present": "tensor(float)"}
    scans, present = _inputs(5)
    (q,) = sess.run(None, {"scans": scans, "present": present.astype(np.float32)})
    with torch.no_grad():
        expected = net(torch.from_numpy(scans), torch.from_numpy(present)).numpy()
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-5)
    assert net.training is False


def test_bool_present_is_the_default_input_type() -> None:
    sess = _session(export_onnx(make_q_network("single")))
    assert [(i.name, i.type) for i in sess.get_inputs()] == [
        ("scans", "tensor(float)"),
        ("present", "tensor(bool)"),
    ]
    with pytest.raises(ValueError, match="present_dtype"):
        export_onnx(make_q_network("single"), present_dtype="int")  # type: ignore[arg-type]


def test_fusion_export_cli(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app
    from fusionrl.models.weights import save

    net = make_q_network("late-conv", seed=2)
    weights = save(
        tmp_path / "w.safetensors", net, architecture="late-conv", version=4, learner_step=40
    )
    out = tmp_path / "late-conv.onnx"
    result = CliRunner().invoke(app, ["export", "--weights", str(weights), "--onnx", str(out)])
    assert result.exit_code == 0, result.output
    assert "late-conv, version 4, learner step 40" in result.output
    scans, present = _inputs(3)
    (q,) = _session(out.read_bytes()).run(None, {"scans": scans, "present": present})
    with torch.no_grad():
        expected = net.eval()(torch.from_numpy(scans), torch.from_numpy(present)).numpy()
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-5)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not weights at all")
    result = CliRunner().invoke(app, ["export", "--weights", str(bad), "--onnx", str(out)])
    assert result.exit_code == 2 and "error:" in result.output


def _prev_inputs(b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    scans, present = _inputs(b)
    prev = np.arange(b, dtype=np.int64) % (PREV_NONE + 1)  # every value 0..7, PREV_NONE too
    return scans, present, prev


@pytest.mark.parametrize("present_dtype", ["bool", "float"])
def test_a_network_that_reads_the_previous_action_exports_it_as_a_third_input(
    present_dtype: Literal["bool", "float"],
) -> None:
    net = make_q_network("late-acc-prev", seed=0).eval()
    with torch.no_grad():  # make the previous action matter, so a wrong feed shows
        net.fc1.weight[:, -(PREV_NONE + 1) :] *= 10
    data = export_onnx(net, present_dtype=present_dtype, action_rule="no-undo")
    sess = _session(data)
    mask_type = "tensor(bool)" if present_dtype == "bool" else "tensor(float)"
    assert [(i.name, i.type, i.shape) for i in sess.get_inputs()] == [
        ("scans", "tensor(float)", ["batch", 3, 128]),
        ("present", mask_type, ["batch", 3]),
        (PREV_INPUT_NAME, "tensor(int64)", ["batch"]),
    ]
    assert input_names(net) == (*INPUT_NAMES, "prev_action")
    assert metadata(data) == {"action_rule": "no-undo", NEEDS_PREV_KEY: "1"}
    for b in (1, 8, 24):  # dynamic batch
        scans, present, prev = _prev_inputs(b)
        feed_mask = present if present_dtype == "bool" else present.astype(np.float32)
        (q,) = sess.run(None, {"scans": scans, "present": feed_mask, "prev_action": prev})
        with torch.no_grad():
            expected = net(*(torch.from_numpy(x) for x in (scans, present, prev))).numpy()
            none = net(
                torch.from_numpy(scans), torch.from_numpy(present), torch.full((b,), PREV_NONE)
            ).numpy()
        assert q.shape == (b, 7)
        np.testing.assert_allclose(q, expected, rtol=0, atol=1e-5)
        if b > 1:  # the input is read: other previous actions give other Q-values
            moved = np.abs(expected - none).max(axis=1)
            assert (moved[prev != PREV_NONE] > 1e-3).all() and (moved[prev == PREV_NONE] == 0).all()
    with pytest.raises(ValueError, match="prev_action"):  # a feed without it is refused
        sess.run(None, {"scans": scans, "present": feed_mask})
    assert net.training is False


def test_fusion_export_of_a_previous_action_network(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app
    from fusionrl.models.weights import save

    net = make_q_network("late-acc-prev", seed=3)
    weights = save(
        tmp_path / "p.safetensors", net, architecture="late-acc-prev", version=2, learner_step=9
    )
    out = tmp_path / "p.onnx"
    cmd = ["export", "--weights", str(weights), "--onnx", str(out), "--float-mask"]
    result = CliRunner().invoke(app, cmd)
    assert result.exit_code == 0, result.output
    data = out.read_bytes()
    assert metadata(data) == {NEEDS_PREV_KEY: "1"}
    sess = _session(data)
    assert [i.name for i in sess.get_inputs()] == ["scans", "present", "prev_action"]
    scans, present, prev = _prev_inputs(9)
    (q,) = sess.run(
        None, {"scans": scans, "present": present.astype(np.float32), "prev_action": prev}
    )
    with torch.no_grad():
        expected = net.eval()(*(torch.from_numpy(x) for x in (scans, present, prev))).numpy()
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-5)
