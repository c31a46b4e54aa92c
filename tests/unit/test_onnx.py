"""ONNX export: onnxruntime gives the same Q-values as torch within 1e-5, for every network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from fusionrl.models import ARCHITECTURES, make_q_network
from fusionrl.models.export import export_onnx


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
    sess = _session(export_onnx(net))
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
