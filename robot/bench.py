"""``fusion bench robot``: the policy node's inference time, ONNX against torch.

Both runtimes get the same network (the ONNX graph exported from the weights file in memory)
and the same observations, one at a time as the policy node decides, with every fourth
observation missing a corner (the mask changes the work of neither). The two must choose the
same actions; the figures are per decision, with the ``q -> argmax`` included.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bench_inference"]


def bench_inference(weights: str | Path, *, calls: int = 2000) -> dict[str, Any]:
    from models.export import export_onnx
    from models.weights import build, load
    from robot.inference import OnnxPolicy, TorchPolicy

    torch_policy = TorchPolicy(weights)
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = Path(tmp) / "policy.onnx"
        export_onnx(build(load(weights)), onnx_path)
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
