"""Real `fusion actor` processes share one experience budget (fusionrl/actors/pacing.py).

Two actors with ``budget_actors = 1`` on one router: each counts the other's liveliness token,
so together they take the warm-up of one actor, not one each. Each process runs with a gate on
``import torch`` that holds until the test opens it: both tokens are out while torch is still
held, which is what lets `fusion scale` see new actors join on a loaded machine (torch takes
many seconds to import there), and the budget starts only once both actors see each other.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import child_env, wait_for

from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session

pytestmark = pytest.mark.integration

RUN = "itest-pacing"
K = 2
WARMUP = 40  # env steps of the warm-up of one actor: 20 vector steps of K = 2

CONFIG = f"""
[actor]
num_envs = {K}
warmup_env_steps = {WARMUP}
env_steps_per_update = 4.0
budget_actors = 1
max_pause_s = 60.0
weights_wait_s = 0.0
replay_wait_s = 0.0
publish_batch = 4096
stats_period_s = 0.2
"""

# Hold `import torch` until the file argv[1] exists, then run `fusion` with the rest of argv.
GATE = r"""
import importlib.abc, os, sys, time
flag = sys.argv[1]
class Gate(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch":
            while not os.path.exists(flag):
                time.sleep(0.05)
        return None
sys.meta_path.insert(0, Gate())
sys.argv = ["fusion", *sys.argv[2:]]
from fusionrl.app.cli import main
main()
"""


def _record(sample: Any, records: dict[str, dict[str, Any]]) -> None:
    record = json.loads(sample.payload.to_bytes())
    if "actor/env_steps" in record:
        records[str(sample.key_expr)] = record


def test_actors_join_before_torch_and_share_one_warmup(
    router_endpoint: str, tmp_path: Path
) -> None:
    config = tmp_path / "actor.toml"
    config.write_text(CONFIG)
    flag = tmp_path / "torch-may-load"
    keys = Keys(RUN)
    alive: set[str] = set()
    records: dict[str, dict[str, Any]] = {}
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                GATE,
                str(flag),
                "actor",
                "--run",
                RUN,
                "--connect",
                router_endpoint,
                "--config",
                str(config),
                "--index",
                str(i),
            ],
            env=child_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for i in range(2)
    ]
    try:
        with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
            sub = session.liveliness().declare_subscriber(
                keys.alive_all, lambda s: alive.add(str(s.key_expr)), history=True
            )
            deadline = time.monotonic() + 60
            want = {keys.alive("actor", f"actor-{i}") for i in range(2)}
            while not want <= alive and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
        # both joined while torch was still held back by the gate
        assert want <= alive, alive
        assert all(p.poll() is None for p in procs)
        flag.touch()
        # each takes its half of the warm-up, then waits for a learner that never comes
        with open_session(ZenohConfig(run=RUN, connect=(router_endpoint,))) as session:
            sub = session.declare_subscriber(keys.stats_all, lambda s: _record(s, records))
            wait_for(
                lambda: (
                    len(records) == 2
                    and all(r.get("actor/paused_s", 0) > 0.5 for r in records.values())
                ),
                60,
                "both actors waiting for the learner",
            )
            sub.undeclare()
        assert {r["actor/budget_share"] for r in records.values()} == {0.5}
        # what is left of each one's half, less than a vector step: why it waits
        credits = [r["actor/budget_credit"] for r in records.values()]
        assert all(c is not None and 0 <= c < K for c in credits), credits
        deadline = time.monotonic() + 60
        out = []
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            _, err = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            out.append(err.decode(errors="replace"))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    steps = []
    for err in out:
        found = re.search(r"stopped after (\d+) env steps", err)
        assert found, err[-2000:]
        steps.append(int(found.group(1)))
    assert steps == [WARMUP // 2, WARMUP // 2], steps
