"""`fusion sweep` over the real commands at a tiny budget: one model, one seed, trained by
`fusion train --seed 0`, evaluated on the four sensor sets and exported; a second run of the
same command finds it complete and trains nothing. The sweep's logic (resuming, refining from
the same seed's teacher) is tested over a fake trainer in tests/unit/test_sweep.py."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conftest import child_env, fusion_argv

pytestmark = pytest.mark.integration

# One actor, a small replay, no learning-curve evaluator: the run is too short for its period.
CONFIG = """
[replay]
capacity = 4000
min_size_to_sample = 256
[cluster]
actors = 1
evaluator = false
"""


@pytest.mark.timeout(240)
def test_fusion_sweep_trains_evaluates_exports_and_then_skips(tmp_path: Path) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(CONFIG)
    out, work = tmp_path / "results", tmp_path / "work"
    args = [
        "sweep",
        "--architecture",
        "single",
        "--seeds",
        "0",
        "--updates",
        "200",
        "--episodes",
        "5",
        "--config",
        str(config),
        "--out-dir",
        str(out),
        "--work",
        str(work),
        "--json",
    ]
    done = subprocess.run(
        fusion_argv(*args),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=200,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    state = json.loads(done.stdout.strip().splitlines()[-1])["jobs"]["single-s0"]
    assert state["state"] == "done" and state["train_cpu_s"] > 0
    summary = json.loads((out / "runs" / "single-s0" / "summary.json").read_text())
    assert summary["ended_by"] == "budget" and summary["learner_steps"] >= 200
    assert (
        summary["seed"] == 0
        and summary["seeds"]["learner"] == summary["settings"]["learner"]["seed"]
    )
    assert len(summary["git"]["commit"]) == 40
    for sensors in ("all", "robot+corner1", "robot+corner2", "robot"):
        record = json.loads((out / "evals" / f"single__s0__{sensors}.json").read_text())
        assert record["train_seed"] == 0 and len(record["returns"]) == 5
    assert (out / "evals" / "random__all.json").is_file()
    again = subprocess.run(
        fusion_argv(*args),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert again.returncode == 0, again.stderr[-4000:]
    assert "skipped" in again.stderr and "training" not in again.stderr
