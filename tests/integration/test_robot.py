"""The robot side with real processes and real zenoh over loopback TCP (docs/robot.md).

- ``fusion robot --lockstep`` runs whole episodes end to end (router, three sensor nodes, the
  policy node, the plant), with the outcomes of ``fusion eval`` on the same starts;
- in real time, with a corner node killed (SIGKILL) the policy node goes on deciding every tick
  on what it has and marks the sensor absent within the deadline; restarted, it is present
  again; scans with the wrong shape or NaNs are rejected, counted, and never used.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import child_env, fusion_argv, stop_process, wait_for

from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.robot.scan import Scan, decode_action, encode_scan

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An acc-dp network of its own (the tests do not depend on results/, which a reproduction
    rewrites): untrained, so its episodes mostly run to the 100-step limit."""
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save

    path = tmp_path_factory.mktemp("robot") / "acc-dp.safetensors"
    net = make_q_network("acc-dp", seed=3)
    return save(path, net, architecture="acc-dp", version=1, learner_step=0)


@pytest.fixture(scope="module")
def prev_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A late-acc-prev network (it reads the previous action), its one-hot columns of fc1
    scaled up so that its actions depend on that input: a policy node that fed it wrongly, or
    forgot to clear it at an episode's end, would act otherwise than fusion eval."""
    import torch

    from fusionrl.core.spec import PREV_ACTIONS
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save

    path = tmp_path_factory.mktemp("robot") / "late-acc-prev.safetensors"
    net = make_q_network("late-acc-prev", seed=3)
    with torch.no_grad():
        net.fc1.weight[:, -PREV_ACTIONS:] *= 10
    return save(path, net, architecture="late-acc-prev", version=1, learner_step=0)


@pytest.mark.parametrize(
    ("arch", "rule"), [("acc-dp", "greedy"), ("acc-dp", "no-undo"), ("late-acc-prev", "greedy")]
)
def test_fusion_robot_lockstep_runs_episodes_like_fusion_eval(
    tmp_path: Path, weights: Path, prev_weights: Path, arch: str, rule: str
) -> None:
    from fusionrl.core.config import ArenaConfig
    from fusionrl.evaluation import evaluate, load_configs

    if arch == "late-acc-prev":
        weights = prev_weights
    out = tmp_path / "record.json"
    done = subprocess.run(
        fusion_argv(
            "robot",
            "--weights",
            str(weights),
            "--lockstep",
            "--episodes",
            "3",
            "--out",
            str(out),
            "--log-dir",
            str(tmp_path / "logs"),
            "--timeout-s",
            "90",
            "--run",
            f"rb-{uuid.uuid4().hex[:6]}",
            "--set",
            f"robot.action_rule={rule}",
        ),
        # a 40-step time limit keeps the untrained network's episodes short
        env={**child_env(), "FUSION_ARENA__MAX_EPISODE_STEPS": "40"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    logs = {p.name: p.read_text()[-2000:] for p in (tmp_path / "logs").glob("*.log")}
    assert done.returncode == 0, (done.stderr, logs)
    assert f"{arch} · lockstep · 3 starts" in done.stdout
    record = json.loads(out.read_text())
    assert record["episodes"] == 3 and record["robot"]["mode"] == "lockstep"
    assert record["robot"]["stalled_episodes"] == 0
    assert record["robot"]["present_share"] == [1.0, 1.0, 1.0]
    ref = evaluate(
        weights,
        configs=load_configs()[:3],
        sensors="all",
        arena=ArenaConfig(max_episode_steps=40),
        rule=rule,
    )
    assert ref.lengths.max() <= 40
    np.testing.assert_allclose(record["returns"], ref.returns, rtol=0, atol=1e-9)
    assert record["successes"] == ref.successes.tolist()
    assert record["lengths"] == ref.lengths.tolist()


def test_fusion_robot_table_json_holds_the_cells_its_table_shows(
    tmp_path: Path, weights: Path
) -> None:
    """``fusion robot table --json``: real lock-step runs of two link conditions, one start each;
    its JSON holds each cell's summary as the run's record has it, and the same command without
    --json (the records kept, so no run again) prints the table with those figures."""
    out_dir = tmp_path / "table"
    argv = [
        "robot",
        "table",
        "--weights",
        str(weights),
        "--out-dir",
        str(out_dir),
        "--conditions",
        "none,loss-60",
        "--episodes",
        "1",
        "--log-dir",
        str(tmp_path / "logs"),
    ]
    env = {**child_env(), "FUSION_ARENA__MAX_EPISODE_STEPS": "20"}
    done = subprocess.run(
        fusion_argv(*argv, "--json"), env=env, capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stderr[-2000:]
    data = json.loads(done.stdout)
    assert data["table"] == str(out_dir / "table.md") and data["policies"] == ["acc-dp"]
    assert [r["condition"] for r in data["rows"]] == ["none", "loss-60"]
    assert data["starts_per_cell"] == [1]
    for row in data["rows"]:
        cell = row["cells"]["acc-dp"]
        record = json.loads(Path(cell["record"]).read_text())
        for key in ("success_rate", "within_10cm", "median_return"):
            assert cell[key] == record["summary"][key]
        assert cell["episodes"] == 1
        assert row["corners_present"] == record["robot"]["present_share"][1:]
    assert data["rows"][0]["corners_present"] == [1.0, 1.0]
    assert max(data["rows"][1]["corners_present"]) < 1.0  # 60% of the corner scans lost

    text = subprocess.run(fusion_argv(*argv), env=env, capture_output=True, text=True, timeout=60)
    assert text.returncode == 0, text.stderr[-2000:]
    assert text.stdout.rstrip("\n") == (out_dir / "table.md").read_text().rstrip("\n")
    rows = [line for line in text.stdout.splitlines() if line.startswith("| ") and "%" in line]
    assert len(rows) == 2
    for line, row in zip(rows, data["rows"], strict=True):
        link, cell, present = (c.strip() for c in line.strip("| ").split(" | "))
        c = row["cells"]["acc-dp"]
        assert link == row["link"]
        assert cell == (
            f"{c['success_rate']:.0%} / {c['within_10cm']:.0%} / {c['median_return']:.2f}"
        )
        assert present == ", ".join(f"{p:.0%}" for p in row["corners_present"])
    assert "Starts per cell: 1." in text.stdout


class _Watch:
    """The test's own view: every action (arrival time, message) and the policy's stats."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.actions: list[tuple[float, Any]] = []
        self.stats: dict[str, Any] = {}

    def on_action(self, sample: Any) -> None:
        msg = decode_action(sample.payload.to_bytes())
        with self.lock:
            self.actions.append((time.time(), msg))

    def on_stats(self, sample: Any) -> None:
        with self.lock:
            self.stats = json.loads(sample.payload.to_bytes())

    def since(self, t: float) -> list[Any]:
        with self.lock:
            return [m for arrival, m in self.actions if arrival >= t]


def test_the_policy_node_survives_a_dead_corner_and_drops_malformed_scans(
    router_endpoint: str, weights: Path, tmp_path: Path
) -> None:
    run = f"rb-{uuid.uuid4().hex[:6]}"
    common = ["--run", run, "--connect", router_endpoint, "--stats-period-s", "0.2"]
    keys = Keys(run)
    settings = load_settings(None, {"zenoh": {"run": run, "connect": (router_endpoint,)}})
    watch = _Watch()
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(name: str, *args: str) -> None:
        procs[name] = subprocess.Popen(
            fusion_argv("robot", *args, *common),
            env=child_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    with open_session(settings.zenoh) as session:
        subs = [
            session.declare_subscriber(keys.robot_action, watch.on_action),
            session.declare_subscriber(keys.stats("policy", "policy"), watch.on_stats),
        ]
        try:
            # corner 2 has no node: only the test's malformed scans arrive on its key
            trace = tmp_path / "trace.jsonl"
            start(
                "policy", "policy", "--weights", str(weights), "--set", f"robot.trace_path={trace}"
            )
            start("robot", "sensor", "--sensor", "robot")
            start("corner1", "sensor", "--sensor", "corner1")
            start("plant", "plant", "--require", "robot", "--require", "corner1")
            wait_for(
                lambda: sum(m.present == (True, True, False) for m in watch.since(0)) >= 5,
                60,
                "actions fused from the robot lidar and corner 1",
            )

            # malformed scans on corner 2's key: counted by reason, never used
            for i in range(3):
                bad = encode_scan(Scan(2, i, 1, time.time(), np.ones(64, np.float32)))
                session.put(keys.robot_scan("corner2"), bad)
            nan = np.ones(128, np.float32)
            nan[5] = np.nan
            for i in range(2):
                session.put(
                    keys.robot_scan("corner2"), encode_scan(Scan(2, 3 + i, 1, time.time(), nan))
                )
            wait_for(
                lambda: (
                    watch.stats.get("policy/rejected[corner2.bad_shape]") == 3
                    and watch.stats.get("policy/rejected[corner2.bad_value]") == 2
                ),
                10,
                "the policy's count of corner 2's malformed scans",
            )
            assert not any(m.present[2] for m in watch.since(0))

            # corner 1's node dies: every tick goes on, on the robot's lidar alone
            procs["corner1"].kill()
            procs["corner1"].wait()
            t_kill = time.time()
            time.sleep(1.5)
            after = watch.since(t_kill)
            assert len(after) >= 12, len(after)  # 10 Hz, never stalled
            ticks = np.diff([m.tick for m in after])
            # one decision per tick, in order; a loaded machine may make it skip one now and then
            assert (ticks >= 1).all() and (ticks > 1).sum() <= 2, ticks
            assert all(m.present[0] for m in after)
            # absent within the deadline: once max_age_s (0.1 s) and a tick have passed
            late = [m for m in after if m.decided_time_s > t_kill + 0.1 + 0.1 + 0.05]
            assert late and not any(m.present[1] for m in late)
            first_absent = next(m for m in after if not m.present[1])
            assert first_absent.decided_time_s - t_kill < 0.25
            assert watch.stats["policy/present[corner1]"] is False

            # restarted: present again, and counted as a restart (a new epoch)
            t_restart = time.time()
            start("corner1", "sensor", "--sensor", "corner1")
            wait_for(
                lambda: any(m.present[1] for m in watch.since(t_restart)),
                60,
                "corner 1 present again after its restart",
            )
            wait_for(lambda: watch.stats.get("policy/restarts[corner1]") == 1, 5, "a restart")
            assert watch.stats["policy/missed_ticks"] <= 2
            assert procs["plant"].poll() is None and procs["policy"].poll() is None
        finally:
            for proc in procs.values():
                stop_process(proc)
            for sub in subs:
                sub.undeclare()
    _check_trace(trace, t_kill=t_kill, t_restart=t_restart, published=len(watch.since(0)))


def _check_trace(path: Path, *, t_kill: float, t_restart: float, published: int) -> None:
    """The policy node's tick trace (written at its exit) holds every tick it decided with the
    arrivals it saw: corner 2 never, corner 1 not between its death and its restart. Every
    action the test received was decided, so the trace has at least that many ticks (how many
    there are depends on how long the restart took: no fixed count)."""
    from fusionrl.robot.trace import read_trace, summarize_ticks

    head, ticks = read_trace(path)
    assert head["settings"]["adaptive"] is True and head["wait_s"] == 0.05
    assert published >= 20 and len(ticks) >= published, (published, len(ticks))
    assert all(r.arrivals[2] is None for r in ticks)
    dead = [r for r in ticks if t_kill + 0.1 < r.tick * head["tick_s"] < t_restart]
    assert len(dead) >= 10 and all(r.arrivals[1] is None for r in dead)
    assert all(r.arrivals[0] is not None for r in dead)
    summary = summarize_ticks(ticks)
    assert summary["sensors"]["robot"]["arrival_s"]["n"] >= len(dead)
    out = subprocess.run(
        fusion_argv("robot", "trace", str(path), "--json"),
        env=child_env(),
        capture_output=True,
        text=True,
        check=True,
    )
    doc = json.loads(out.stdout)
    assert doc["summary"]["ticks"] == summary["ticks"]
    assert set(doc["rules"]) >= {"fixed", "q0.99, worth 0", "worth 0.2"}
