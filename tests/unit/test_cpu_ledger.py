"""Where a local run's CPU goes: the /proc readers, the supervisor's ledger and the summary's
shares (fusionrl.app.children.CpuLedger, fusionrl.app.summary.cpu_shares, fusionrl.core.stats)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from fusionrl.app.children import CpuLedger
from fusionrl.app.summary import cpu_shares
from fusionrl.core.stats import host_cpu_seconds, process_cpu_seconds

# spins until it has used 0.3 CPU seconds of its own, says so, then sleeps
SPINNER = (
    "import time\n"
    "while time.process_time() < 0.3: pass\n"
    "print('spun', flush=True)\n"
    "time.sleep(30)\n"
)


def test_a_process_cpu_seconds_are_read_from_proc() -> None:
    proc = subprocess.Popen([sys.executable, "-c", SPINNER], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "spun"
        used = process_cpu_seconds(proc.pid)
        assert used is not None and used >= 0.29  # clock ticks of 10 ms
    finally:
        proc.kill()
        proc.wait()
    assert process_cpu_seconds(proc.pid) is None  # gone
    mine = process_cpu_seconds(os.getpid())
    assert mine is not None and abs(mine - time.process_time()) < 0.1


def test_the_machine_busy_seconds_grow_and_stay_below_its_capacity() -> None:
    first = host_cpu_seconds()
    assert first is not None
    t0 = time.process_time()
    while time.process_time() - t0 < 0.2:
        pass
    second = host_cpu_seconds()
    assert second is not None
    busy, total = (b - a for a, b in zip(first, second, strict=True))
    assert 0.15 <= busy <= total


def test_the_ledger_keeps_a_restarted_childs_earlier_seconds() -> None:
    readings = {11: 2.0, 12: 0.5}
    hosts = iter([(100.0, 400.0), (130.0, 440.0)])
    ledger = CpuLedger(readings.get, lambda: next(hosts))
    ledger.observe("learner", 11)
    readings[11] = 3.0
    ledger.observe("learner", 11)  # the same process, further on
    ledger.observe("actor-0", 12)
    ledger.observe("learner", 21)  # a new process whose /proc cannot be read yet: ignored
    assert ledger.totals() == {"actor-0": 0.5, "learner": 3.0}
    readings[21] = 1.25
    ledger.observe("learner", 21)  # restarted: the first process's 3.0 stay
    ledger.observe("evaluator", None)  # not started
    assert ledger.totals() == {"actor-0": 0.5, "learner": 4.25}
    ledger.observe_host()
    assert ledger.host() == {"busy_s": 30.0, "capacity_s": 40.0}


def test_the_shares_sum_actors_by_role_and_say_what_others_took() -> None:
    cpu = cpu_shares(
        {"learner": 40.0, "actor-0": 15.0, "actor-1": 15.0, "router": 5.0, "supervisor": 5.0},
        {"busy_s": 90.0, "capacity_s": 100.0},
    )
    assert cpu["by_role_s"] == {"learner": 40.0, "actor": 30.0, "router": 5.0, "supervisor": 5.0}
    assert cpu["run_s"] == 80.0
    assert cpu["share"] == {
        "learner": 0.4,
        "actor": 0.3,
        "router": 0.05,
        "supervisor": 0.05,
        "other processes": 0.1,
        "idle": 0.1,
    }
    assert sum(cpu["share"].values()) == pytest.approx(1.0)
    assert "share" not in cpu_shares({"learner": 1.0}, None)  # no machine figures: seconds only
