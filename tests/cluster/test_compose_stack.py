"""The cluster on a real Docker engine, driven through docker-compose.yml itself (`make
cluster-test`; docs/cluster.md, "Tests of this deployment").

One stack for the module, as a user brings it up: `fusion certs`, `fusion deploy secrets`, then
`docker-compose up -d` with the repository's compose file and one override of settings (the
documented way to change them: a shorter budget, smaller arenas). Then, in order, each test
building on the last: every role seen from the host through the published TLS port, the learner
learning; `fusion scale actors 4 --compose` and back to 1, the run's experience budget holding;
a refused login and an actor that cannot publish weights; an actor on another Docker network
joining through the published port only; the replay killed (restored from its volume with
everything it acknowledged); the learner killed (resumed from its checkpoint); `down` then `up`
(the run resumes); the budget's end (policy and summary.json in the learner's volume, and the
host's `fusion eval` of that policy beating standing still on starts drawn for this test); and
the robot profile's parts, each its own router user, driving episodes through the same
secured router; and everything it made removed.

A crash is a SIGKILL of the container's main process from the host, as the kernel's OOM killer
would send it: Docker counts `docker kill` as a manual stop and never restarts such a
container, whatever its restart policy (measured on Docker 20.10: RestartCount 0 under both
`unless-stopped` and `on-failure`), while a process that dies is restarted.

The figures it measures (up to the first update, rates with 1, 2 and 4 actors, memory per
container, the time each fault took to heal) are printed and written to
build/cluster-figures.json; none of them is asserted.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import wait_for

from fusionrl.core.net import free_port

pytestmark = pytest.mark.cluster

REPO = Path(__file__).resolve().parents[2]
FUSION = str(REPO / ".venv" / "bin" / "fusion") if (REPO / ".venv").is_dir() else "fusion"
IMAGE = os.environ.get("FUSION_IMAGE", "fusionrl:cpu")
RUN = "ci"
# The learner's budget: first more than the tests before the restart can reach, then, at the
# restart of test_down_then_up, the step it stopped at plus FINAL_UPDATES (a new budget in the
# override, as a user extends or shortens a run), so the end comes at a known point whatever
# the machine's speed.
FIRST_BUDGET = 1_000_000
FINAL_UPDATES = 8_000
EVAL_STARTS, EVAL_SEED = 50, 2027  # drawn for this test; no recipe was tuned on them
FIGURES: dict[str, Any] = {}
FIGURES_FILE = REPO / "build" / "cluster-figures.json"

OVERRIDE = """
# the settings of this test, as a user would set theirs (deploy/compose.override.example.yml)
services:
  replay:
    environment:
      FUSION_REPLAY__SNAPSHOT_PERIOD_S: "30"
  learner:
    environment:
      FUSION_LEARNER__TOTAL_UPDATES: "{budget}"
      FUSION_LEARNER__CHECKPOINT_PERIOD_S: "10"
  actor:
    environment:
      FUSION_ACTOR__NUM_ENVS: "4"
"""


def poll(pred: Callable[[], Any], timeout_s: float, what: str, every_s: float = 1.0) -> Any:
    """conftest's wait_for, once a second: most conditions here cost a zenoh session."""
    return wait_for(pred, timeout_s, what, every_s)


def figure(name: str, value: Any) -> None:
    FIGURES[name] = value
    print(f"[figure] {name}: {value}")


class Stack:
    """The compose project of this module and the host-side commands that talk to it."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.project = f"fusionrl-ci-{os.getpid()}"
        self.remote_net = f"{self.project}-remote"
        self.port = free_port()
        docker("network", "create", self.remote_net)
        # The router's port is published on the host address of another Docker network: the
        # gateway of that network is this host, so its containers reach the router through
        # the published port only (test_an_actor_on_another_network...).
        self.gateway = docker(
            "network", "inspect", "-f", "{{(index .IPAM.Config 0).Gateway}}", self.remote_net
        ).stdout.strip()
        self.certs = tmp / "certs"
        run([FUSION, "certs", str(self.certs), "--host", self.gateway])
        secrets = tmp / "secrets.env"
        run([FUSION, "deploy", "secrets", "--env-file", str(secrets), "--robot"])
        self.passwords = dict(
            line.split("=", 1) for line in secrets.read_text().splitlines() if "=" in line
        )
        override = self.override = tmp / "override.yml"
        self.set_budget(FIRST_BUDGET)
        base = {k: v for k, v in os.environ.items() if not k.startswith(("FUSION", "COMPOSE_"))}
        self.compose_env = {
            **base,
            **self.passwords,
            "COMPOSE_PROJECT_NAME": self.project,
            "COMPOSE_FILE": f"{REPO / 'docker-compose.yml'}{os.pathsep}{override}",
            "FUSION_IMAGE": IMAGE,
            "FUSION_RUN": RUN,
            "FUSION_CERTS_DIR": str(self.certs),
            "FUSION_ROUTER_BIND": self.gateway,
            "FUSION_ROUTER_PORT": str(self.port),
        }
        self.endpoint = f"tls/{self.gateway}:{self.port}"

    def set_budget(self, updates: int) -> None:
        self.budget = updates
        self.override.write_text(OVERRIDE.format(budget=updates))

    # -- compose and docker
    def compose(self, *args: str, timeout_s: float = 300) -> subprocess.CompletedProcess[str]:
        return run(["docker-compose", *args], env=self.compose_env, timeout_s=timeout_s)

    def container(self, service: str) -> str:
        ids = self.compose("ps", "-q", service).stdout.split()
        assert len(ids) == 1, f"{service}: expected one container, got {ids}"
        return ids[0]

    def inspect(self, container: str, fmt: str) -> str:
        return docker("inspect", "-f", fmt, container).stdout.strip()

    def crash(self, service: str) -> tuple[str, int]:
        """SIGKILL the service's main process from the host; its container and restart count."""
        cid = self.container(service)
        restarts = int(self.inspect(cid, "{{.RestartCount}}"))
        os.kill(int(self.inspect(cid, "{{.State.Pid}}")), 9)
        return cid, restarts

    # -- the host side, as an operator
    def host_env(self, user: str) -> dict[str, str]:
        return {
            **{k: v for k, v in os.environ.items() if not k.startswith(("FUSION", "COMPOSE_"))},
            "FUSION_ZENOH__RUN": RUN,
            "FUSION_ZENOH__CONNECT": self.endpoint,
            "FUSION_ZENOH__USER": user,
            "FUSION_ZENOH__PASSWORD": self.passwords[f"FUSIONRL_{user.upper()}_PASSWORD"],
            "FUSION_ZENOH__TLS_ROOT_CA": str(self.certs / "ca.pem"),
        }

    def snapshot(self) -> dict[str, Any]:
        """`fusion monitor --once --json` from the host through the published port."""
        done = run([FUSION, "monitor", "--once", "--json"], env=self.host_env("monitor"))
        return json.loads(done.stdout)

    def members(self, role: str, snap: dict[str, Any] | None = None) -> dict[str, Any]:
        """Live members of ``role``: id -> stats."""
        snap = snap or self.snapshot()
        return {i: m["stats"] for i, m in snap["roles"].get(role, {}).items() if m["alive"]}

    def one(self, role: str, snap: dict[str, Any] | None = None) -> dict[str, Any]:
        found = self.members(role, snap)
        return next(iter(found.values())) if len(found) == 1 else {}


def run(
    argv: list[str], *, env: dict[str, str] | None = None, timeout_s: float = 120
) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        argv, env=env, capture_output=True, text=True, timeout=timeout_s, cwd=REPO, check=False
    )
    if done.returncode != 0:
        raise AssertionError(
            f"{' '.join(argv)} -> {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        )
    return done


def docker(*args: str, timeout_s: float = 120) -> subprocess.CompletedProcess[str]:
    return run(["docker", *args], timeout_s=timeout_s)


def leftovers(project: str) -> list[str]:
    label = f"label=com.docker.compose.project={project}"
    out = []
    for kind in ("container", "volume", "network"):
        cmd = ["docker", kind, "ls", "-q", "--filter", label]
        if kind == "container":
            cmd.insert(3, "-a")
        out += [f"{kind} {x}" for x in run(cmd).stdout.split()]
    return out


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    if (
        shutil.which("docker-compose") is None
        or subprocess.run(
            ["docker", "image", "inspect", IMAGE], capture_output=True, check=False
        ).returncode
    ):
        pytest.fail(f"needs docker-compose and the image {IMAGE}: run `make cluster-test`")
    s = Stack(tmp_path_factory.mktemp("cluster"))
    try:
        yield s
    finally:
        subprocess.run(["docker", "rm", "-f", f"{s.project}-remote-actor"], capture_output=True)
        subprocess.run(
            ["docker-compose", "--profile", "robot", "down", "-v", "--remove-orphans", "-t", "5"],
            env=s.compose_env,
            cwd=REPO,
            capture_output=True,
            timeout=180,
        )
        subprocess.run(["docker", "network", "rm", s.remote_net], capture_output=True)
        FIGURES_FILE.parent.mkdir(exist_ok=True)
        FIGURES_FILE.write_text(json.dumps(FIGURES, indent=2) + "\n")
        print(f"figures: {FIGURES_FILE}")


def test_up_every_role_is_seen_from_the_host_and_the_learner_learns(stack: Stack) -> None:
    t0 = time.monotonic()
    stack.compose("up", "-d")
    figure("up_s", round(time.monotonic() - t0, 1))
    states = stack.compose("ps").stdout
    for service in ("router", "replay", "learner", "actor"):
        assert f"{stack.project}_{service}_1" in states, states
    first = poll(
        lambda: (stack.one("learner").get("learner/learner_steps") or 0) > 0,
        240,
        "the learner's first update",
    )
    assert first
    figure("up_to_first_update_s", round(time.monotonic() - t0, 1))
    snap = stack.snapshot()
    assert set(stack.members("replay", snap)) == {"replay"}
    assert set(stack.members("learner", snap)) == {"learner"}
    actors = stack.members("actor", snap)
    assert len(actors) == 1 and next(iter(actors)).startswith("actor-"), actors
    steps = stack.one("learner", snap)["learner/learner_steps"]
    poll(
        lambda: stack.one("learner").get("learner/learner_steps", 0) > steps + 100,
        120,
        "the learner's update count to rise",
    )


def _window(stack: Stack, seconds: float) -> dict[str, float]:
    """Learner updates and the actors' env steps over ``seconds``, from two snapshots."""
    a = stack.snapshot()
    time.sleep(seconds)
    b = stack.snapshot()
    la, lb = stack.one("learner", a), stack.one("learner", b)
    aa, ab = stack.members("actor", a), stack.members("actor", b)
    both = set(aa) & set(ab)
    dt = lb["time_s"] - la["time_s"]
    updates = lb["learner/learner_steps"] - la["learner/learner_steps"]
    env_steps = sum(ab[i]["actor/env_steps"] - aa[i]["actor/env_steps"] for i in both)
    return {"dt_s": dt, "updates": updates, "env_steps": env_steps}


def test_scale_to_four_actors_and_back_from_the_command_line(stack: Stack) -> None:
    env = {**stack.compose_env, **stack.host_env("operator")}
    budget_per_update = 2 * 4.0  # the local preset: budget_actors x env_steps_per_update
    for n in (1, 2, 4, 1):
        run([FUSION, "scale", "actors", str(n), "--compose"], env=env, timeout_s=300)
        poll(lambda n=n: len(stack.members("actor")) == n, 180, f"{n} actors alive", 2.0)
        assert len(stack.compose("ps", "-q", "actor").stdout.split()) == n
        time.sleep(10)  # past a newcomer's warm-up
        w = _window(stack, 20)
        assert w["updates"] > 0, f"the learner stalled with {n} actors: {w}"
        ratio = w["env_steps"] / w["updates"]
        # one budget for the run, whatever the number of actors (fusionrl/actors/pacing.py); the
        # margin covers an actor's batch of K arenas and the snapshots' staleness
        assert ratio <= 1.5 * budget_per_update, f"{n} actors took {ratio:.1f} per update: {w}"
        figure(
            f"compose_{n}_actors",
            {
                "updates_per_s": round(w["updates"] / w["dt_s"], 1),
                "env_steps_per_s": round(w["env_steps"] / w["dt_s"], 1),
                "env_steps_per_update": round(ratio, 2),
            },
        )
        if n == 4:
            stats = docker("stats", "--no-stream", "--format", "{{.Name}} {{.MemUsage}}").stdout
            figure(
                "memory",
                {
                    line.split()[0]: line.split()[1]
                    for line in stats.splitlines()
                    if line.startswith(stack.project)
                },
            )
    gone = stack.snapshot()["roles"]["actor"]
    assert sum(m["alive"] for m in gone.values()) == 1


def test_a_wrong_password_is_refused_and_an_actor_cannot_publish_weights(stack: Stack) -> None:
    env = {**stack.host_env("operator"), "FUSION_ZENOH__PASSWORD": "not-the-password-1234"}
    done = subprocess.run(
        [FUSION, "monitor", "--once", "--json"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2 and "zenoh" in done.stderr, done.stderr
    # The shared actor user (compose replicas share it, docs/cluster.md "Identity in compose")
    # may receive weights, never publish them: a marker put as `actor` reaches no subscriber.
    probe = REPO / "tests" / "cluster" / "weights_probe.py"
    done = run([str(REPO / ".venv" / "bin" / "python"), str(probe)], env=stack.host_env("actor"))
    result = json.loads(done.stdout)
    assert result["learner_weights_received"] > 0, result  # the subscription works...
    assert result["marker_received"] == 0, result  # ...and the actor's own put is dropped


def test_an_actor_on_another_network_joins_through_the_published_port_only(stack: Stack) -> None:
    name = f"{stack.project}-remote-actor"
    docker(
        "run",
        "-d",
        "--init",
        "--name",
        name,
        "--network",
        stack.remote_net,
        "--sysctl",
        "net.ipv4.tcp_retries2=5",
        "-e",
        "FUSION_PRESET=local",
        "-e",
        f"FUSION_ZENOH__RUN={RUN}",
        "-e",
        f"FUSION_ZENOH__CONNECT={stack.endpoint}",
        "-e",
        "FUSION_ZENOH__MODE=client",
        "-e",
        "FUSION_ZENOH__USER=actor",
        "-e",
        f"FUSION_ZENOH__PASSWORD={stack.passwords['FUSIONRL_ACTOR_PASSWORD']}",
        "-e",
        "FUSION_ZENOH__TLS_ROOT_CA=/certs/ca.pem",
        "-e",
        "FUSION_ACTOR__NUM_ENVS=4",
        "-v",
        f"{stack.certs / 'ca.pem'}:/certs/ca.pem:ro",
        IMAGE,
        "actor",
        "--id",
        "actor-remote",
        "--index",
        "900",
    )
    # compose's network and its names are out of reach: only the published port leads in
    reach = docker(
        "run",
        "--rm",
        "--network",
        stack.remote_net,
        "--entrypoint",
        "python",
        IMAGE,
        "-c",
        "import socket\n"
        "try:\n socket.create_connection(('router', 7447), 3); print('reached')\n"
        "except OSError as e: print('unreachable', type(e).__name__)",
    ).stdout
    assert reach.startswith("unreachable"), reach
    stats = poll(
        lambda: (
            (stack.members("actor").get("actor-remote") or {}).get(
                "actor/insert_acked_transitions", 0
            )
            > 0
            and stack.members("actor")["actor-remote"]
        ),
        180,
        "the remote actor's experience acknowledged by the replay",
        2.0,
    )
    assert stats["actor/insert_acked_transitions"] > 0
    docker("rm", "-f", name)
    poll(lambda: "actor-remote" not in stack.members("actor"), 60, "the remote actor gone", 2.0)


def test_a_killed_replay_comes_back_with_everything_it_acknowledged(stack: Stack) -> None:
    snap = stack.snapshot()
    actors = stack.members("actor", snap).values()
    acked = sum(s.get("actor/insert_acked_transitions", 0) for s in actors)
    held_before = stack.one("replay", snap)["replay/size"]
    assert acked > 0 and held_before > 0
    t0 = time.monotonic()
    cid, restarts = stack.crash("replay")
    poll(lambda: int(stack.inspect(cid, "{{.RestartCount}}")) > restarts, 60, "a restart")

    def restored() -> dict[str, Any]:
        rec = stack.one("replay")  # a restarted replay restores a snapshot or replays its log
        back = rec.get("replay/restored_from") or rec.get("replay/log_replayed_messages")
        return rec if back else {}

    rec = poll(restored, 180, "the restarted replay's first stats", 2.0)
    figure("replay_kill_heal_s", round(time.monotonic() - t0, 1))
    held_at_start = rec["replay/restored_transitions"]
    # everything the replay held at its last record before the kill is back, and every
    # transition an actor had seen acknowledged, as far as FIFO eviction kept them
    assert held_at_start >= held_before, (held_at_start, held_before, rec)
    assert held_at_start >= min(acked, rec["replay/capacity"]), (held_at_start, acked, rec)
    figure(
        "replay_restored",
        {
            "transitions": held_at_start,
            "held_before_kill": held_before,
            "restore_s": rec.get("replay/restore_s"),
            "log_replay_s": rec.get("replay/log_replay_s"),
        },
    )


def _newest_checkpoint(stack: Stack) -> int:
    listing = docker("exec", stack.container("learner"), "ls", "/data/checkpoints").stdout
    steps = [int(m.group(1)) for m in re.finditer(r"ckpt-(\d+)", listing)]
    assert steps, listing
    return max(steps)


def test_a_killed_learner_resumes_from_its_checkpoint(stack: Stack) -> None:
    poll(lambda: (stack.one("learner").get("learner/learner_steps") or 0) > 0, 120, "updates")
    newest = _newest_checkpoint(stack)
    t0 = time.monotonic()
    cid, restarts = stack.crash("learner")
    poll(lambda: int(stack.inspect(cid, "{{.RestartCount}}")) > restarts, 60, "a restart")
    rec = poll(
        lambda: (r := stack.one("learner")).get("learner/resumed_from_step") is not None and r,
        180,
        "the restarted learner's stats",
        2.0,
    )
    figure("learner_kill_heal_s", round(time.monotonic() - t0, 1))
    assert rec["learner/resumed_from_step"] >= newest > 0, (rec, newest)
    assert rec["learner/learner_steps"] >= rec["learner/resumed_from_step"]


def test_down_then_up_resumes_the_run_with_a_new_budget(stack: Stack) -> None:
    snap = stack.snapshot()
    steps = stack.one("learner", snap)["learner/learner_steps"]
    size = stack.one("replay", snap)["replay/size"]
    stack.compose("down", timeout_s=180)  # SIGTERM: a last checkpoint and a last snapshot
    assert not stack.compose("ps", "-q").stdout.split()
    stack.set_budget(steps + FINAL_UPDATES)
    t0 = time.monotonic()
    stack.compose("up", "-d")
    rec = poll(
        lambda: (r := stack.one("learner")).get("learner/resumed_from_step") is not None and r,
        240,
        "the learner back",
        2.0,
    )
    assert rec["learner/resumed_from_step"] >= steps, (rec, steps)
    assert rec["learner/total_updates"] == stack.budget
    replay = poll(
        lambda: stack.one("replay").get("replay/restored_from") and stack.one("replay"),
        120,
        "the replay back",
        2.0,
    )
    assert replay["replay/restored_transitions"] >= size, (replay, size)
    figure("down_up_resume_s", round(time.monotonic() - t0, 1))


def test_the_run_ends_by_its_budget_and_its_policy_beats_standing_still(stack: Stack) -> None:
    from fusionrl.arena import world
    from fusionrl.evaluation import draw_configs, save_configs

    cid = stack.container("learner")
    poll(lambda: stack.inspect(cid, "{{.State.Status}}") == "exited", 900, "the budget", 5.0)
    assert stack.inspect(cid, "{{.State.ExitCode}}") == "0"
    out = stack.tmp / "learner"
    out.mkdir()
    docker("cp", f"{cid}:/data/checkpoints/summary.json", str(out / "summary.json"))
    docker("cp", f"{cid}:/data/checkpoints/policy.safetensors", str(out / "policy.safetensors"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ended_by"] == "budget" and summary["learner_steps"] == stack.budget, summary
    assert summary["settings"]["zenoh"]["password"] == "<redacted>"
    assert stack.passwords["FUSIONRL_LEARNER_PASSWORD"] not in (out / "summary.json").read_text()

    configs = draw_configs(EVAL_STARTS, EVAL_SEED)
    save_configs(stack.tmp / "starts.json", configs, seed=EVAL_SEED)
    done = run(
        [
            FUSION,
            "eval",
            "--weights",
            str(out / "policy.safetensors"),
            "--starts",
            str(stack.tmp / "starts.json"),
            "--json",
        ],
        timeout_s=600,
    )
    quality = json.loads(done.stdout)["quality"]
    start = world.can_distances(configs[:, :3], configs[:, 3:])
    still_within = float(np.mean(start <= 0.10))
    figure("policy", {k: round(v, 3) for k, v in quality.items() if isinstance(v, float)})
    # standing still ends where it started; the policy ends closer and returns more
    assert quality["median_final_distance_m"] < 0.8 * float(np.median(start)), quality
    assert quality["within_10cm"] >= still_within + 0.15, quality
    assert quality["median_return"] > quality["stand_still_median_return"], quality


def test_the_robot_profile_runs_under_the_secured_router(stack: Stack) -> None:
    """The robot side's parts, each its own container and its own router user (sensor-<s>,
    policy, plant), drive episodes of the shipped acc-dp policy through the training stack's
    secured router: a part that could not log in, or whose keys the router denied, would leave
    the plant without scans or actions and the episodes stalled."""
    parts = ["robot-sensor-robot", "robot-sensor-corner1", "robot-sensor-corner2", "robot-policy"]
    stack.compose("--profile", "robot", "up", "-d", *parts)
    done = stack.compose(
        "--profile",
        "robot",
        "run",
        "--rm",
        "robot-plant",
        "robot",
        "plant",
        "--episodes",
        "3",
        "--out",
        "/data/runs/robot.json",
        timeout_s=600,
    )
    print(done.stdout[-600:])
    record = json.loads(
        docker(
            "run",
            "--rm",
            "-v",
            f"{stack.project}_robot-runs:/runs",
            "--entrypoint",
            "cat",
            IMAGE,
            "/runs/robot.json",
        ).stdout
    )
    assert int(record["summary"]["episodes"]) == 3, record["summary"]
    assert record["robot"]["stalled_episodes"] == 0, record["robot"]
    figure(
        "robot_profile",
        {
            "success_rate": record["summary"]["success_rate"],
            "latency_p50_s": record["robot"]["latency_s"]["p50"],
        },
    )


def test_down_removes_everything_it_made(stack: Stack) -> None:
    stack.compose("--profile", "robot", "down", "-v", "--remove-orphans", timeout_s=180)
    docker("network", "rm", stack.remote_net)
    assert leftovers(stack.project) == []
    names = docker("network", "ls", "--format", "{{.Name}}").stdout.split()
    assert stack.remote_net not in names
