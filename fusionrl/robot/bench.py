"""``fusion bench robot``: the policy node's inference time, ONNX against torch, and the cost
of a scan on each wire.

Inference: both runtimes get the same network (the ONNX graph exported from the weights file
in memory) and the same observations, one at a time as the policy node decides, with every
fourth observation missing a corner (the mask changes the work of neither). The two must choose the
same actions; the figures are per decision, with the ``q -> argmax`` included.

Wire (:func:`bench_wire`): one scan encoded as its sensor node does and decoded as the policy
node does, on our own message (``fusionrl.robot.scan``) and as a ROS 2 LaserScan (CDR plus
rmw_zenoh's attachment, ``fusionrl.robot.ros``), with the bytes each puts on the link.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bench_inference", "bench_wire"]


def bench_inference(weights: str | Path, *, calls: int = 2000) -> dict[str, Any]:
    from fusionrl.models.export import export_onnx
    from fusionrl.models.weights import build, load
    from fusionrl.robot.inference import OnnxPolicy, TorchPolicy

    torch_policy = TorchPolicy(weights)
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = Path(tmp) / "policy.onnx"
        loaded = load(weights)
        # the recorded rule travels with the model, so both runtimes act under the same rule
        export_onnx(build(loaded), onnx_path, action_rule=loaded.action_rule)
        onnx_policy = OnnxPolicy(onnx_path)
    rng = np.random.default_rng(0)
    scans = (rng.random((calls, 3, 128)) * 5.6).astype(np.float32)
    present = np.ones((calls, 3), dtype=bool)
    present[::4, 1] = False
    out: dict[str, Any] = {"weights": str(weights), "runtimes": {}}
    actions = {}
    for policy in (onnx_policy, torch_policy):
        for i in range(min(50, calls)):  # warm-up
            policy(scans[i], present[i])
        times = np.empty(calls)
        acts = np.empty(calls, dtype=np.int64)
        for i in range(calls):
            t0 = time.perf_counter()
            acts[i] = policy(scans[i], present[i])
            times[i] = time.perf_counter() - t0
        actions[policy.kind] = acts
        out["runtimes"][policy.kind] = {
            "calls": calls,
            "p50_s": float(np.quantile(times, 0.5)),
            "p99_s": float(np.quantile(times, 0.99)),
            "mean_s": float(times.mean()),
        }
    out["same_actions"] = float(np.mean(actions["onnx"] == actions["torch"]))
    return out


def bench_wire(*, calls: int = 5000) -> dict[str, Any]:
    """Encode and decode time (p50, p99, per scan) and bytes per scan on both wires; the
    decoded ranges must equal the sent ones on both."""
    from fusionrl.robot.ros.cdr import encode_laserscan
    from fusionrl.robot.ros.names import Attachment, encode_attachment
    from fusionrl.robot.ros.scans import FRAME_IDS, to_laserscan
    from fusionrl.robot.ros.topics import decode_ros_scan
    from fusionrl.robot.scan import Scan, decode_scan, encode_scan

    rng = np.random.default_rng(0)
    ranges = (rng.random((calls, 128)) * 5.5 + 0.05).astype(np.float32)
    ranges[:, ::16] = 0.0  # no echo on some beams, as a real scan has
    gid = bytes(range(16))

    def fusion_encode(i: int) -> tuple[bytes, bytes | None]:
        return encode_scan(Scan(1, i, 7, 100.0 + 0.1 * i, ranges[i])), None

    def fusion_decode(i: int, payload: bytes, att: bytes | None) -> np.ndarray:
        return decode_scan(payload, expect_sensor=1).ranges

    def ros_encode(i: int) -> tuple[bytes, bytes | None]:
        msg = to_laserscan(
            ranges[i],
            capture_time_s=100.0 + 0.1 * i,
            frame_id=FRAME_IDS["corner1"],
            scan_time_s=0.1,
        )
        return encode_laserscan(msg), encode_attachment(Attachment(i + 1, time.time_ns(), gid))

    def ros_decode(i: int, payload: bytes, att: bytes | None) -> np.ndarray:
        return decode_ros_scan(1, payload, att).ranges

    out: dict[str, Any] = {"calls": calls, "wires": {}}
    for wire, encode, decode in (
        ("fusion", fusion_encode, fusion_decode),
        ("ros2", ros_encode, ros_decode),
    ):
        enc = np.empty(calls)
        dec = np.empty(calls)
        size = 0
        for i in range(calls):
            t0 = time.perf_counter()
            payload, att = encode(i)
            t1 = time.perf_counter()
            got = decode(i, payload, att)
            t2 = time.perf_counter()
            enc[i], dec[i] = t1 - t0, t2 - t1
            if not np.array_equal(got, ranges[i]):
                raise RuntimeError(f"{wire}: scan {i} did not decode to the ranges sent")
            size = len(payload) + (0 if att is None else len(att))
        out["wires"][wire] = {
            "bytes": size,
            "encode_p50_s": float(np.quantile(enc, 0.5)),
            "encode_p99_s": float(np.quantile(enc, 0.99)),
            "decode_p50_s": float(np.quantile(dec, 0.5)),
            "decode_p99_s": float(np.quantile(dec, 0.99)),
        }
    return out
