"""The local cluster for real: `fusion train` starts router, replay, learner and actors as
processes on loopback; we watch it through zenoh, scale it, kill parts of it, and stop it.

One cluster serves the tests of this module, in order (a module-scoped fixture); a small config
keeps it within about a minute on 2 busy cores. A second, fake-role run checks the budget end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from conftest import child_env, fusion_argv, stop_process

from fusionrl.app.children import ClusterError, RoleCommands
from fusionrl.app.control import request_actors
from fusionrl.app.monitor import ClusterView
from fusionrl.app.supervisor import run_local
from fusionrl.core.config import ZenohConfig, load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.provenance import git_state
from fusionrl.core.session import open_session

pytestmark = pytest.mark.integration

CONFIG = """
[replay]
capacity = 20000
min_size_to_sample = 200
snapshot_period_s = 5.0

[learner]
total_updates = 1000000
threads = 1
publish_period_updates = 20
checkpoint_period_s = 2.0

[actor]
num_envs = 4
max_env_steps_per_s = 300.0
publish_batch = 64

[cluster]
actors = 2
router_port = 0
evaluate = false
restart_backoff_s = 0.5
stop_timeout_s = 15.0
"""


def _wait(what: str, cond: Callable[[], Any], timeout_s: float, period_s: float = 0.2) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(period_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@dataclass
class Cluster:
    """The running `fusion train` and a live view of its members (one zenoh session)."""

    proc: subprocess.Popen[bytes]
    run: str
    run_dir: Path
    zcfg: ZenohConfig
    view: ClusterView
    pids: set[int] = field(default_factory=set)

    def snap(self) -> dict[str, Any]:
        snap = self.view.snapshot()
        for members in snap["roles"].values():
            for m in members.values():
                if isinstance(m["stats"].get("pid"), int):
                    self.pids.add(m["stats"]["pid"])
        return snap

    def alive(self, role: str) -> dict[str, dict[str, Any]]:
        return {i: m for i, m in self.snap()["roles"].get(role, {}).items() if m["alive"]}

    def stat(self, role: str, ident: str, key: str) -> Any:
        member = self.snap()["roles"].get(role, {}).get(ident)
        return member["stats"].get(key) if member and member["alive"] else None

    def steps(self) -> int:
        return int(self.stat("learner", "learner", "learner/learner_steps") or 0)

    def log(self) -> str:
        return (self.run_dir.parent / "train.out").read_text(errors="replace")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    runs = tmp_path_factory.mktemp("runs")
    config = runs / "test.toml"
    config.write_text(CONFIG)
    run = f"itest-{uuid.uuid4().hex[:8]}"
    out = open(runs / "train.out", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        fusion_argv("train", "--run", run, "--config", str(config), "--runs-dir", str(runs)),
        env=child_env(),
        stdout=out,
        stderr=subprocess.STDOUT,
    )
    run_dir = runs / run
    try:
        endpoint = _wait("runs/<run>/endpoint", lambda: _read(run_dir / "endpoint"), 60, 0.1)
        zcfg = ZenohConfig(run=run, connect=(endpoint,))
        view = ClusterView(Keys(run))
        with open_session(zcfg) as session:
            keys = Keys(run)
            subs = [
                session.liveliness().declare_subscriber(
                    keys.alive_all, view.on_alive, history=True
                ),
                session.declare_subscriber(keys.stats_all, view.on_stats),
            ]
            yield Cluster(proc, run, run_dir, zcfg, view)
            for sub in subs:
                sub.undeclare()
    finally:
        stop_process(proc, 60.0)
        out.close()


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip() or None
    except FileNotFoundError:
        return None


def test_replay_fills_and_learner_advances(cluster: Cluster) -> None:
    size = _wait(
        "replay size >= 200",
        lambda: (cluster.stat("replay", "replay", "replay/size") or 0) >= 200,
        90,
    )
    assert size
    first = _wait("learner steps > 0", cluster.steps, 60)
    _wait("learner advancing", lambda: cluster.steps() > first + 20, 60)


def test_new_weights_reach_the_actors(cluster: Cluster) -> None:
    def versions() -> dict[str, int]:
        return {
            i: m["stats"].get("actor/weights_version") or 0
            for i, m in cluster.alive("actor").items()
        }

    start = _wait("two actors with weights", lambda: (v := versions()) and len(v) == 2 and v, 60)
    _wait(
        "every actor's weights version rises",
        lambda: all(versions().get(i, 0) > v for i, v in start.items()),
        60,
    )


def test_monitor_once_json_reports_every_role(cluster: Cluster) -> None:
    # `--once` reports the members alive at that moment: wait until every role has joined
    # (the learner imports torch and builds its networks after the others are up)
    roles = ("replay", "learner", "actor", "supervisor")

    def joined() -> bool:
        snap = cluster.view.snapshot()["roles"]
        return all(any(m["alive"] and m["stats"] for m in snap.get(r, {}).values()) for r in roles)

    _wait("every role's first stats record", joined, 90)
    res = subprocess.run(
        fusion_argv(
            "monitor",
            "--run",
            cluster.run,
            "--connect",
            cluster.zcfg.connect[0],
            "--once",
            "--json",
            "--timeout-s",
            "10",
        ),
        env=child_env(),
        capture_output=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr.decode()
    snap = json.loads(res.stdout)
    for role in roles:
        members = snap["roles"].get(role, {})
        assert any(m["alive"] and m["stats"] for m in members.values()), (role, snap)


def test_scale_actors_up_then_down(cluster: Cluster) -> None:
    # Above cluster.max_actors (64 by default) the supervisor refuses, naming the bound: anyone
    # on the host reaches the local router, so control/actors must not accept any n.
    res = subprocess.run(
        fusion_argv(
            "scale", "actors", "65", "--run", cluster.run, "--connect", cluster.zcfg.connect[0]
        ),
        env=child_env(),
        capture_output=True,
        timeout=60,
    )
    assert res.returncode == 1, (res.stdout, res.stderr.decode())
    assert "n=65 is above cluster.max_actors=64" in res.stderr.decode()
    for n in (3, 1):
        res = subprocess.run(
            fusion_argv(
                "scale",
                "actors",
                str(n),
                "--run",
                cluster.run,
                "--connect",
                cluster.zcfg.connect[0],
                "--json",
                "--timeout-s",
                "90",
            ),
            env=child_env(),
            capture_output=True,
            timeout=120,
        )
        assert res.returncode == 0, (res.stdout, res.stderr.decode())
        assert json.loads(res.stdout)["alive"] == n
        assert (
            len(
                _wait(
                    f"{n} live actors",
                    lambda n=n: len(cluster.alive("actor")) == n and cluster.alive("actor"),
                    30,
                )
            )
            == n
        )
    assert set(cluster.alive("actor")) == {"actor-0"}
    # The learner went on through it all.
    steps = cluster.steps()
    _wait("learner still advancing", lambda: cluster.steps() > steps, 60)


def test_a_sigkilled_actor_is_restarted_and_training_goes_on(cluster: Cluster) -> None:
    old_pid = _wait("actor-0 pid", lambda: cluster.stat("actor", "actor-0", "pid"), 30)
    steps = cluster.steps()
    os.kill(old_pid, signal.SIGKILL)
    _wait(
        "actor-0 back with a new pid",
        lambda: (pid := cluster.stat("actor", "actor-0", "pid")) and pid != old_pid,
        90,
    )
    _wait("learner advancing", lambda: cluster.steps() > steps, 60)
    assert "actor-0 exited -9; restarting" in cluster.log()


def test_a_killed_learner_resumes_from_its_checkpoint(cluster: Cluster) -> None:
    _wait(
        "a learner checkpoint",
        lambda: cluster.stat("learner", "learner", "learner/checkpoint_age_s") is not None,
        60,
    )
    old_pid = cluster.stat("learner", "learner", "pid")
    os.kill(old_pid, signal.SIGKILL)

    def resumed() -> int | None:
        member = cluster.snap()["roles"].get("learner", {}).get("learner")
        if not member or member["stats"].get("pid") in (None, old_pid):
            return None
        return member["stats"].get("learner/resumed_from_step")

    step = _wait("the learner back, resumed from a checkpoint", resumed, 120)
    assert step > 0
    assert cluster.steps() >= step


def test_sigterm_stops_every_child_cleanly(cluster: Cluster) -> None:
    cluster.snap()  # collect the pids of the current children
    children = {p for p in cluster.pids if p != cluster.proc.pid}
    cluster.proc.send_signal(signal.SIGTERM)
    rc = cluster.proc.wait(90)
    assert rc == 130, cluster.log()[-3000:]
    orphans = {p for p in children if _pid_alive(p)}
    assert not orphans, f"children left running: {orphans}"
    for sub in (
        "config.toml",
        "logs/learner.log",
        "logs/replay.log",
        "logs/router.log",
        "logs/actor-0.log",
        "stats.jsonl",
    ):
        assert (cluster.run_dir / sub).exists(), sub
    assert list((cluster.run_dir / "checkpoints").glob("*")), "the learner wrote no checkpoint"
    assert list((cluster.run_dir / "snapshots").glob("*")), "the replay wrote no snapshot"
    text = cluster.log()
    assert "stopped learner (exit 0)" in text and "stopped replay (exit 0)" in text
    summary = json.loads((cluster.run_dir / "summary.json").read_text())
    assert summary["ended_by"] == "interrupted" and summary["evaluation"] is None
    assert summary["learner_steps"] > 0 and summary["env_steps"] > 0
    # where the CPU went, read from /proc by the supervisor: every real child used some, the
    # learner and the actors most of the run's, and the shares of the machine add up to one
    cpu = summary["cpu"]
    for role in ("router", "replay", "learner", "actor", "supervisor"):
        assert cpu["by_role_s"][role] > 0, (role, cpu)
    assert cpu["by_role_s"]["learner"] > cpu["by_role_s"]["router"]
    assert sum(cpu["share"].values()) == pytest.approx(1.0, abs=0.02)
    records = [json.loads(line) for line in (cluster.run_dir / "stats.jsonl").open()]
    published = [r for r in records if "supervisor/cpu_s[learner]" in r]
    assert published and published[-1]["supervisor/cpu_s[learner]"] <= cpu["by_role_s"]["learner"]
    # where the run came from (fusionrl/core/provenance.py): the commit of this checkout, the
    # versions
    assert summary["git"]["commit"] == git_state()["commit"]
    assert isinstance(summary["git"]["dirty"], bool)
    assert summary["versions"]["fusionrl"] and summary["versions"]["torch"].startswith("2.13")


# ------------------------------------------------------------------ fake roles: the budget end

FAKE_ROLE = """
import signal, sys, time
from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.provenance import git_state
from fusionrl.core.session import open_session
from fusionrl.core.stats import Announcer

config, role, ident = sys.argv[1], sys.argv[2], sys.argv[3]
s = load_settings(config)
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
with open_session(s.zenoh) as z:
    a = Announcer(z, Keys(s.zenoh.run), role=role, ident=ident)
    steps = 0
    while not stop:
        steps += 50
        a.publish({"learner/learner_steps": steps, "actor/env_steps": steps})
        if role == "learner" and steps >= s.learner.total_updates:
            break
        time.sleep(0.1)
    a.close()
"""


def test_run_local_ends_at_the_learner_budget(tmp_path: Path) -> None:
    script = tmp_path / "fake_role.py"
    script.write_text(FAKE_ROLE)

    class Fake(RoleCommands):
        def _fake(self, role: str, ident: str) -> list[str]:
            return [sys.executable, str(script), str(self.config_path), role, ident]

        def replay(self, endpoint: str) -> list[str]:
            return self._fake("replay", "replay")

        def learner(self, endpoint: str) -> list[str]:
            return self._fake("learner", "learner")

        def actor(self, endpoint: str, index: int) -> list[str]:
            return self._fake("actor", f"actor-{index}")

        def evaluator(self, endpoint: str) -> list[str]:
            return self._fake("evaluator", "evaluator")

    settings = load_settings(
        None,
        {
            "zenoh": {"run": f"fake-{uuid.uuid4().hex[:6]}"},
            "learner": {"total_updates": 500},
            "cluster": {"router_port": 0, "actors": 2},
        },
    )
    lines: list[str] = []
    result = run_local(settings, run_dir=tmp_path / "run", commands=Fake, log=lines.append)
    assert result.reason == "budget", lines
    assert result.learner_steps >= 500
    assert result.env_steps > 0
    assert all(rc == 0 for rc in result.exit_codes.values()), result.exit_codes
    assert "evaluator" in result.exit_codes  # the learning-curve process ran beside them
    # Nobody answers control/actors once the run is over.
    zcfg = ZenohConfig(run=settings.zenoh.run, connect=(result.endpoint,), open_timeout_s=1.0)
    with pytest.raises(Exception):  # noqa: B017 - no router any more: open or get fails
        request_actors(zcfg, None, timeout_s=1.0)


def test_a_configuration_error_in_a_child_ends_the_run_at_once(tmp_path: Path) -> None:
    class BadReplay(RoleCommands):
        def replay(self, endpoint: str) -> list[str]:
            return [sys.executable, "-c", "import sys; print('error: replay.x: bad'); sys.exit(2)"]

        def learner(self, endpoint: str) -> list[str]:
            return [sys.executable, "-c", "import time; time.sleep(60)"]

        def actor(self, endpoint: str, index: int) -> list[str]:
            return [sys.executable, "-c", "import time; time.sleep(60)"]

        evaluator = learner

    settings = load_settings(
        None, {"zenoh": {"run": f"bad-{uuid.uuid4().hex[:6]}"}, "cluster": {"router_port": 0}}
    )
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match=r"replay exited 2[\s\S]*replay.x: bad"):
        run_local(settings, run_dir=tmp_path / "run", commands=BadReplay)
    assert time.monotonic() - t0 < 30  # no backoff loop, and the sleepers were stopped


def test_the_final_evaluation_compares_policy_and_random_on_the_same_starts(tmp_path: Path) -> None:
    import numpy as np
    from rich.console import Console

    from fusionrl.app.summary import finish_run
    from fusionrl.app.supervisor import RunResult
    from fusionrl.arena import SearchPickEnv, world
    from fusionrl.evaluation import load_configs, references
    from fusionrl.models import make_q_network
    from fusionrl.models import weights as model_weights
    from fusionrl.models.policy import q_values

    policy = tmp_path / "policy.safetensors"
    net = make_q_network("late-acc").eval()
    model_weights.save(policy, net, architecture="late-acc", version=1, learner_step=0)
    settings = load_settings(None, {"cluster": {"eval_episodes": 4}})
    result = RunResult(
        reason="budget",
        wall_s=1.0,
        learner_steps=0,
        env_steps=0,
        restarts={},
        exit_codes={},
        policy_path=policy,
        stats_path=tmp_path / "stats.jsonl",
        endpoint="tcp/127.0.0.1:1",
    )
    console = Console(record=True, width=200)
    summary = finish_run(settings, result, run_dir=tmp_path, console=console)
    evaluation = summary["evaluation"]
    assert evaluation["episodes"] == 4
    starts = load_configs()[:4]  # the first shipped starts, in order
    returns = {n: np.array(evaluation[n]["returns"]) for n in ("policy", "random", "scripted")}
    # the policy's returns are this network's greedy episodes from those starts, each one
    # stepped alone in the single env
    env = SearchPickEnv(backend="vector", config=settings.arena)
    for i, start in enumerate(starts):
        obs, _ = env.reset(options={"robot": start[:3], "can": start[3:]})
        total, done = 0.0, False
        while not done:
            action = int(q_values(net, obs["scans"][None], obs["present"][None]).argmax())
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        assert returns["policy"][i] == pytest.approx(total, abs=1e-4), i
    # the references ran on the same starts: standing still earns the start's reward every
    # step; random (seed 0) and scripted are those starts' episodes; the controller grips
    steps = settings.arena.max_episode_steps
    stand_still = world.distance_rewards(world.can_distances(starts[:, :3], starts[:, 3:])) * steps
    assert evaluation["stand_still"]["median_return"] == pytest.approx(np.median(stand_still))
    refs = references(starts, seed=0)
    np.testing.assert_allclose(returns["random"], refs["random"].returns, atol=1e-9)
    np.testing.assert_allclose(returns["scripted"], refs["scripted"].returns, atol=1e-9)
    assert evaluation["scripted"]["success_rate"] == 1.0
    # the score is the median over the starts of (policy - random) / (scripted - random)
    q = evaluation["quality"]
    gap = returns["scripted"] - returns["random"]
    score = np.median((returns["policy"] - returns["random"]) / gap)
    assert np.abs(gap).min() > 1e-9 and q["normalised_score"] == pytest.approx(score)
    assert q["scripted_median_return"] > q["stand_still_median_return"] > q["random_median_return"]
    assert q["median_return"] == pytest.approx(np.median(returns["policy"]))
    # beside it, the same weights under the no-undo rule on the same starts
    from fusionrl.evaluation import evaluate

    ruled = evaluate(str(policy), configs=starts, sensors="all", rule="no-undo")
    assert evaluation["no_undo"]["mean_return"] == pytest.approx(float(ruled.returns.mean()))
    assert evaluation["no_undo"]["episodes"] == 4
    text = console.export_text()
    assert "greedy evaluation on 4 fixed starts" in text and "stand-still" in text
    assert "no-undo rule" in text
