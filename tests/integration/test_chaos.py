"""The fault suite's short version (tests/tooling/chaos.py; scripts/chaos.sh runs the long one): a
real `fusion train` with the newest replay snapshot corrupted and the replay SIGKILLed, an actor
SIGKILLed, the router SIGKILLed and restarted, and (as root) the snapshot folder's disk full,
each at a random learner step. What must hold is checked inside ``run_chaos``, which raises
``ChaosError`` naming the broken invariant; here the report's numbers are checked as well.
(A killed learner resuming from its checkpoint is tests/integration/test_cluster.py's.)
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.integration

CHAOS = Path(__file__).resolve().parents[1] / "tooling" / "chaos.py"


def _chaos() -> ModuleType:
    """The suite's module, loaded from its file (the test folders are no packages)."""
    if "chaos" not in sys.modules:
        spec = importlib.util.spec_from_file_location("chaos", CHAOS)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["chaos"] = module  # its dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules["chaos"]


def test_the_short_fault_suite(tmp_path: Path) -> None:
    faults = ["corrupt_snapshot", "kill_actor", "restart_router", "full_disk"]
    run_chaos = _chaos().run_chaos
    report = run_chaos(runs_dir=tmp_path, faults=faults, updates=1500, seed=13, in_process=True)
    assert report.ended_by == "budget" and report.learner_steps == 1500
    assert [f["fault"] for f in report.faults] == faults
    replay = report.faults[0]
    assert replay["restored"] >= replay["acked_before"] > 0  # nothing acknowledged was lost
    assert replay["corrupted"] != replay["expect_from"]  # the older snapshot (or the log) served
    assert report.final_pool >= report.acked_transitions > replay["acked_before"]
    disk = report.faults[3]
    if os.geteuid() == 0:
        assert disk["log_write_errors"] >= 1  # counted, and the replay kept serving
    else:
        assert disk["skipped"].startswith("not root")
