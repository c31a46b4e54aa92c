"""deploy/stack.yml on a Docker Swarm of three machines made on this one (`make swarm-test`;
docs/cluster.md, "Many machines").

The machines are network namespaces, each with its own dockerd, on one bridge
(tests/swarm/swarm_nodes.py; every one of them is removed at the end, whatever happened). Node 1
is the manager and the core node (router, replay, learner); nodes 2 and 3 run the actors. In
order, each test building on the last: the swarm formed, the image on every node, the stack
deployed with `docker stack deploy` and the passwords as Swarm secrets, the learner learning;
`fusion scale actors 12 --swarm fusion` and the run's experience budget holding with 12 actors
of one arena each, watched from the host through the router's host-mode port; node 3 lost (its
link down, then every process of it killed): Swarm marks it down and its actors run again on
node 2, the learner never starved, the replay holding what it acknowledged; node 3 back (its
dockerd started again, its link up): ready again, no actor id twice, no `sender_mismatch`; the
learner's budget moved near (`docker service update`): it exits 0 there and stays down, its
policy and summary on its volume; `docker stack rm` and the teardown leave nothing.

Figures are printed as `[figure] name: value` and written to build/swarm-figures.json; a run
worth keeping is copied to results/cluster/swarm.json by hand (the test never writes over a
committed record).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_for
from swarm_nodes import HOST_ADDR, Nodes, sh

pytestmark = pytest.mark.swarm

REPO = Path(__file__).resolve().parents[2]
FUSION = str(REPO / ".venv" / "bin" / "fusion") if (REPO / ".venv").is_dir() else "fusion"
IMAGE = os.environ.get("FUSION_IMAGE", "fusionrl:cpu")
STACK = "fusion"
RUN = "ci"
ACTORS = 12
FIRST_BUDGET = 1_000_000  # moved to the step reached by test_the_learner_ends...
ROLES = ("actor", "learner", "replay", "monitor", "supervisor", "operator")
FIGURES: dict[str, Any] = {}
LOSS: dict[str, Any] = {}  # what test_node_3_lost... measured, for the starvation check
FIGURES_FILE = REPO / "build" / "swarm-figures.json"  # results/cluster/swarm.json: a kept copy

OVERRIDE = """
version: "3.9"
# the settings of this test, as a user would set theirs: a second -c file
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
      FUSION_ACTOR__NUM_ENVS: "1"
"""


def figure(name: str, value: Any) -> None:
    FIGURES[name] = value
    print(f"[figure] {name}: {value}", flush=True)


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


def _clean_env() -> dict[str, str]:
    return {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("FUSION", "COMPOSE_", "DOCKER_HOST"))
    }


class Swarm:
    """The nodes, the stack on them, and the host-side commands an operator runs."""

    def __init__(self, nodes: Nodes, tmp: Path) -> None:
        self.nodes, self.tmp = nodes, tmp
        self.manager = nodes.manager
        self.endpoint = f"tls/{self.manager.addr}:7447"
        self.certs = tmp / "certs"
        self.budget = FIRST_BUDGET
        self.env = {
            **_clean_env(),
            "DOCKER_HOST": self.manager.host,
            "FUSION_IMAGE": IMAGE,
            "FUSION_RUN": RUN,
        }

    def prepare(self) -> None:
        """Certificates, passwords (as Swarm secrets), the stack file beside its certs."""
        run([FUSION, "certs", str(self.certs), "--host", self.manager.addr])
        env_file = self.tmp / "secrets.env"
        run([FUSION, "deploy", "secrets", "--env-file", str(env_file)])
        self.passwords = dict(
            line.split("=", 1) for line in env_file.read_text().splitlines() if "=" in line
        )
        secrets = self.tmp / "secrets"
        secrets.mkdir()
        for role in ROLES:
            path = secrets / role
            path.write_text(self.passwords[f"FUSIONRL_{role.upper()}_PASSWORD"])
            path.chmod(0o600)
            self.docker("secret", "create", f"fusionrl_{role}_password", str(path))
        # the stack reads ./certs/*.pem beside itself
        shutil.copy(REPO / "deploy" / "stack.yml", self.tmp / "stack.yml")
        (self.tmp / "override.yml").write_text(OVERRIDE.format(budget=self.budget))

    def docker(self, *args: str, timeout_s: float = 180) -> subprocess.CompletedProcess[str]:
        return run(["docker", *args], env=self.env, timeout_s=timeout_s)

    def deploy(self) -> None:
        self.docker(
            "stack",
            "deploy",
            "-c",
            str(self.tmp / "stack.yml"),
            "-c",
            str(self.tmp / "override.yml"),
            STACK,
        )

    def replicas(self) -> dict[str, str]:
        """service -> "running/wanted" of `docker service ls`."""
        out = self.docker("service", "ls", "--format", "{{.Name}} {{.Replicas}}").stdout
        return dict(line.split()[:2] for line in out.splitlines() if line.strip())

    def ended_tasks(self, service: str = "actor") -> dict[str, int]:
        """Tasks of ``service`` that Swarm stopped or that failed, counted by their state and
        error (`docker service ps`): restarts of a replica show here, with the reason (a
        non-zero exit, an unhealthy container)."""
        out = self.docker(
            "service",
            "ps",
            f"{STACK}_{service}",
            "--no-trunc",
            "--filter",
            "desired-state=shutdown",
            "--format",
            "{{.CurrentState}}|{{.Error}}",
        ).stdout
        counts: dict[str, int] = {}
        for line in out.splitlines():
            state, _, error = line.partition("|")
            reason = f"{state.split()[0] if state.split() else '?'}: {error.strip() or '-'}"
            counts[reason] = counts.get(reason, 0) + 1
        return counts

    def running_tasks(self, node: str, service: str = "actor") -> list[str]:
        """Names of the tasks of ``service`` running on node ``node`` (n1..)."""
        nid = self.nodes.node_ids()[node]
        out = self.docker(
            "node",
            "ps",
            nid,
            "--filter",
            "desired-state=running",
            "--format",
            "{{.Name}}|{{.CurrentState}}",
        ).stdout
        return [
            line.split("|")[0]
            for line in out.splitlines()
            if line.startswith(f"{STACK}_{service}.") and "|Running" in line
        ]

    # -- the host side, as an operator, through the router's host-mode port
    def host_env(self, user: str) -> dict[str, str]:
        return {
            **_clean_env(),
            "FUSION_ZENOH__RUN": RUN,
            "FUSION_ZENOH__CONNECT": self.endpoint,
            "FUSION_ZENOH__USER": user,
            "FUSION_ZENOH__PASSWORD": self.passwords[f"FUSIONRL_{user.upper()}_PASSWORD"],
            "FUSION_ZENOH__TLS_ROOT_CA": str(self.certs / "ca.pem"),
        }

    def snapshot(self) -> dict[str, Any]:
        done = run([FUSION, "monitor", "--once", "--json"], env=self.host_env("monitor"))
        return json.loads(done.stdout)

    def try_snapshot(self) -> dict[str, Any] | None:
        try:
            return self.snapshot()
        except (AssertionError, subprocess.TimeoutExpired, ValueError):
            return None

    def members(self, role: str, snap: dict[str, Any] | None = None) -> dict[str, Any]:
        snap = snap or self.snapshot()
        return {i: m["stats"] for i, m in snap["roles"].get(role, {}).items() if m["alive"]}

    def one(self, role: str, snap: dict[str, Any] | None = None) -> dict[str, Any]:
        found = self.members(role, snap)
        return next(iter(found.values())) if len(found) == 1 else {}


class LearnerWatch:
    """Monitor snapshots in a thread: the learner's step over its own clock, to find the
    longest time it went without an update, and the largest sample wait it reported."""

    def __init__(self, swarm: Swarm) -> None:
        self.swarm = swarm
        self.points: list[tuple[float, int, float]] = []
        self.series: list[dict[str, Any]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            snap = self.swarm.try_snapshot()
            rec = self.swarm.one("learner", snap) if snap else {}
            if snap and rec.get("learner/learner_steps") is not None:
                self.points.append(
                    (
                        float(rec["time_s"]),
                        int(rec["learner/learner_steps"]),
                        float(rec.get("learner/sample_wait_s") or 0.0),
                    )
                )
                rep = self.swarm.one("replay", snap)
                self.series.append(
                    {
                        "t_s": round(time.monotonic() - t0, 1),
                        "learner_steps": rec["learner/learner_steps"],
                        "sample_wait_s": round(float(rec.get("learner/sample_wait_s") or 0), 2),
                        "actors_alive": len(self.swarm.members("actor", snap)),
                        "replay_inserted": rep.get("replay/inserted_transitions"),
                        "replay_sampled": rep.get("replay/sampled_transitions"),
                        "replay_refused": rep.get("replay/refused_queries"),
                        "replay_sample_queries": rep.get("replay/sample_queries"),
                    }
                )
            self.stop.wait(1.0)

    def __enter__(self) -> LearnerWatch:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=60)

    def longest_stall_s(self) -> float:
        """Longest span of the learner's clock over which its step did not rise (an upper
        bound: the snapshots' spacing)."""
        pts = sorted(set(self.points))
        worst, since = 0.0, None
        for (t0, s0, _), (t1, s1, _) in zip(pts, pts[1:], strict=False):
            if s1 > s0:
                worst = max(worst, t1 - (since if since is not None else t0))
                since = None
            elif since is None:
                since = t0
        if since is not None and pts:
            worst = max(worst, pts[-1][0] - since)
        return worst

    def flat_spans(self) -> int:
        """Consecutive snapshots between which the learner's step did not rise."""
        pts = sorted(set(self.points))
        return sum(s1 <= s0 for (_, s0, _), (_, s1, _) in zip(pts, pts[1:], strict=False))

    def spacing_s(self) -> float:
        ts = sorted({p[0] for p in self.points})
        return max((b - a for a, b in zip(ts, ts[1:], strict=False)), default=0.0)


@pytest.fixture(scope="module")
def swarm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Swarm]:
    if os.geteuid() != 0 or shutil.which("dockerd") is None or shutil.which("nsenter") is None:
        pytest.fail("needs root, dockerd and nsenter: run `make swarm-test`")
    if subprocess.run(["docker", "image", "inspect", IMAGE], capture_output=True).returncode:
        pytest.fail(f"needs the image {IMAGE}: run `make swarm-test`")
    tmp = tmp_path_factory.mktemp("swarm")
    nodes = Nodes(tmp / "logs")
    t0 = time.monotonic()
    try:
        nodes.start()
        nodes.form_swarm()
        wait_for(
            lambda: nodes.node_states() == {"n1": "ready", "n2": "ready", "n3": "ready"},
            120,
            "3 nodes ready",
            1.0,
        )
        figure("nodes_ready_s", round(time.monotonic() - t0, 1))
        t1 = time.monotonic()
        nodes.load_image(IMAGE)
        figure("image_loaded_on_3_nodes_s", round(time.monotonic() - t1, 1))
        yield Swarm(nodes, tmp)
    finally:
        for node in nodes.nodes:
            print(f"--- dockerd {node.name} (last lines)\n{node.log_tail(8)}")
        nodes.teardown()
        left = nodes.leftovers()
        FIGURES["teardown_leftovers"] = left
        for path in (FIGURES_FILE, tmp / "swarm.json"):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(FIGURES, indent=2) + "\n")
        print(f"figures: {FIGURES_FILE}; leftovers after teardown: {left}")


def test_the_stack_deploys_on_three_nodes_and_the_learner_learns(swarm: Swarm) -> None:
    states = swarm.nodes.node_states()
    assert states == {"n1": "ready", "n2": "ready", "n3": "ready"}, states
    ids = swarm.nodes.node_ids()
    swarm.docker("node", "update", "--label-add", "fusion.role=core", ids["n1"])
    for name in ("n2", "n3"):
        swarm.docker("node", "update", "--label-add", "fusion.actors=true", ids[name])
    for node in swarm.nodes.nodes:
        assert IMAGE in node.docker("images", "--format", "{{.Repository}}:{{.Tag}}").stdout
    swarm.prepare()
    t0 = time.monotonic()
    swarm.deploy()
    want = {f"{STACK}_{s}": "1/1" for s in ("router", "replay", "learner", "actor")}
    wait_for(
        lambda: all(swarm.replicas().get(k) == v for k, v in want.items()),
        300,
        f"the stack's tasks running: {want}",
        2.0,
    )
    figure("deployed_s", round(time.monotonic() - t0, 1))
    assert swarm.replicas()[f"{STACK}_monitor"] == "0/0"
    assert swarm.running_tasks("n1", "router") and swarm.running_tasks("n1", "learner")
    assert swarm.running_tasks("n1", "replay") and not swarm.running_tasks("n1", "actor")
    wait_for(
        lambda: (
            (
                swarm.one("learner", swarm.try_snapshot() or {"roles": {}}).get(
                    "learner/learner_steps"
                )
                or 0
            )
            > 0
        ),
        300,
        "the learner's first update, seen from the host",
        2.0,
    )
    figure("deploy_to_first_update_s", round(time.monotonic() - t0, 1))
    snap = swarm.snapshot()
    assert set(swarm.members("replay", snap)) == {"replay"}
    assert set(swarm.members("learner", snap)) == {"learner"}
    # the slot's hostname gives the id (deploy/entrypoint.sh): replica 1 is actor-actor-1
    assert set(swarm.members("actor", snap)) == {"actor-actor-1"}, swarm.members("actor", snap)


def _window(swarm: Swarm, seconds: float) -> dict[str, float]:
    """Rates over about ``seconds``, each role's over its own records' clock: the learner's
    updates per second and the actors' env steps per second, summed (two roles' records are
    published up to a stats period apart, so a difference of counts across roles would carry
    up to two periods' error at the window's ends)."""
    a = swarm.snapshot()
    time.sleep(seconds)
    b = swarm.snapshot()
    la, lb = swarm.one("learner", a), swarm.one("learner", b)
    aa, ab = swarm.members("actor", a), swarm.members("actor", b)
    both = set(aa) & set(ab)
    dt = lb["time_s"] - la["time_s"]
    env_rate = sum(
        (ab[i]["actor/env_steps"] - aa[i]["actor/env_steps"]) / (ab[i]["time_s"] - aa[i]["time_s"])
        for i in both
    )
    return {
        "dt_s": dt,
        "updates": lb["learner/learner_steps"] - la["learner/learner_steps"],
        "updates_per_s": (lb["learner/learner_steps"] - la["learner/learner_steps"]) / dt,
        "env_steps_per_s": env_rate,
        "actors": len(both),
    }


def test_fusion_scale_swarm_runs_12_actors_and_the_budget_holds(swarm: Swarm) -> None:
    from fusionrl.core.config import load_settings

    settings = load_settings(preset="local")
    actor = settings.actor
    assert actor.budget_actors and actor.env_steps_per_update
    per_update = actor.budget_actors * actor.env_steps_per_update  # the run's, any actor count
    # one weights message's credit for each of the 12: what an actor holds in steady state
    message = settings.learner.publish_period_updates * per_update / ACTORS
    t0 = time.monotonic()
    run(
        [FUSION, "scale", "actors", str(ACTORS), "--swarm", STACK],
        env={**swarm.env, **swarm.host_env("operator")},
        timeout_s=600,
    )
    figure("scale_to_12_converged_s", round(time.monotonic() - t0, 1))
    assert swarm.replicas()[f"{STACK}_actor"] == f"{ACTORS}/{ACTORS}"
    on = {n: len(swarm.running_tasks(n)) for n in ("n1", "n2", "n3")}
    assert on["n1"] == 0 and on["n2"] + on["n3"] == ACTORS and on["n2"] and on["n3"], on
    figure("actors_per_node", on)
    wait_for(
        lambda: len(swarm.members("actor", swarm.try_snapshot() or {"roles": {}})) == ACTORS,
        180,
        f"{ACTORS} actors seen by the monitor",
        2.0,
    )
    figure("scale_to_12_seen_s", round(time.monotonic() - t0, 1))

    def settled() -> bool:
        # the credit the lone actor earned at its larger share and could not spend is paid
        # back first (fusionrl.actors.pacing): the budget's rate holds from then on
        credits = [
            m.get("actor/budget_credit")
            for m in swarm.members("actor", swarm.try_snapshot() or {"roles": {}}).values()
        ]
        return len(credits) == ACTORS and all(c is not None and c <= 2 * message for c in credits)

    wait_for(settled, 300, "every actor's credit down to a weights message's", 2.0)
    figure("scale_to_12_settled_s", round(time.monotonic() - t0, 1))
    # the rate of all 12 needs all 12 in both snapshots: a replica restarted meanwhile (its
    # record missing from one) is waited for and the window taken again
    tries: list[int] = []
    for _ in range(4):
        w = _window(swarm, 60)
        tries.append(int(w["actors"]))
        if w["actors"] == ACTORS:
            break
        wait_for(
            lambda: len(swarm.members("actor", swarm.try_snapshot() or {"roles": {}})) == ACTORS,
            180,
            f"{ACTORS} actors seen by the monitor again",
            2.0,
        )
    figure("budget_window_actors_per_try", tries)
    figure("actor_tasks_ended_by_scale", swarm.ended_tasks())  # restarts, with their reasons
    assert w["actors"] == ACTORS and w["updates"] > 0, w
    ratio = w["env_steps_per_s"] / w["updates_per_s"]
    figure(
        "swarm_12_actors",
        {
            "updates_per_s": round(w["updates_per_s"], 1),
            "env_steps_per_s": round(w["env_steps_per_s"], 1),
            "env_steps_per_update": round(ratio, 2),
            "budget_env_steps_per_update": per_update,
        },
    )
    assert abs(ratio - per_update) <= 0.05 * per_update, (ratio, per_update, w)


def test_node_3_lost_its_actors_run_on_node_2(swarm: Swarm) -> None:
    n3 = swarm.nodes[3]
    lost = swarm.running_tasks("n3")
    assert lost, "no actor on node 3 to lose"
    before = swarm.snapshot()
    with LearnerWatch(swarm) as watch:
        time.sleep(5)
        t0 = time.monotonic()
        n3.link(up=False)  # the cable pulled...
        n3.kill()  # ...and the machine powered off: every process of it, its containers too
        wait_for(lambda: swarm.nodes.node_states().get("n3") == "down", 180, "n3 down", 1.0)
        figure("node_lost_to_down_s", round(time.monotonic() - t0, 1))
        wait_for(lambda: len(swarm.running_tasks("n2")) == ACTORS, 300, "12 actors on n2", 1.0)
        figure("actor_reschedule_s", round(time.monotonic() - t0, 1))
        wait_for(
            lambda: len(swarm.members("actor", swarm.try_snapshot() or {"roles": {}})) == ACTORS,
            240,
            f"{ACTORS} actors alive again",
            2.0,
        )
        figure("node_lost_to_12_actors_alive_s", round(time.monotonic() - t0, 1))
        figure("actor_tasks_ended_by_loss", swarm.ended_tasks())
        steps_back = swarm.one("learner").get("learner/learner_steps", 0)
        time.sleep(60)  # the learner after the loss, with 12 actors again
    stall, spacing = watch.longest_stall_s(), watch.spacing_s()
    waits = [p[2] for p in watch.points]
    learner = swarm.one("learner")
    after = learner.get("learner/learner_steps", 0)
    LOSS.update(
        longest_wait_s=learner.get("learner/longest_batch_wait_s"),
        longest_wait_before_s=swarm.one("learner", before).get("learner/longest_batch_wait_s"),
        stall_s=stall,
        flat=watch.flat_spans(),
        spacing_s=spacing,
        waits=waits,
        rise_after=after - steps_back,
    )
    figure(
        "learner_during_loss",
        {
            "longest_batch_wait_s": LOSS["longest_wait_s"],
            "longest_batch_wait_before_loss_s": LOSS["longest_wait_before_s"],
            "longest_without_update_s": round(stall, 1),
            "snapshot_spacing_max_s": round(spacing, 1),
            "stats_periods_all_waiting": sum(w >= 0.95 for w in waits),
            "snapshots": len(watch.points),
            "updates_in_60s_after_12_actors_back": after - steps_back,
        },
    )
    FIGURES["learner_during_loss_series"] = watch.series
    for row in watch.series:
        print(f"  {row}")
    assert len(watch.points) >= 10, watch.points
    # every transition the replay acknowledged is held (up to its FIFO capacity)
    rep = swarm.one("replay")
    acked, size = rep["replay/acked_transitions"], rep["replay/size"]
    figure(
        "replay_after_loss",
        {
            "acked_transitions": acked,
            "inserted_transitions": rep["replay/inserted_transitions"],
            "size": size,
            "capacity": rep["replay/capacity"],
            "lost_batches": rep.get("replay/lost_batches"),
        },
    )
    assert rep["replay/inserted_transitions"] >= acked > 0, rep
    assert size >= min(acked, rep["replay/capacity"]), rep
    acked_before = swarm.one("replay", before)["replay/acked_transitions"]
    assert acked >= acked_before, (acked, acked_before)


def test_the_learner_never_waited_more_than_10_s_for_a_batch(swarm: Swarm) -> None:
    assert LOSS, "test_node_3_lost... did not run"
    # the learner's own measure (learner/longest_batch_wait_s, docs/stats.md): the longest it
    # waited for one minibatch since its first, over the whole run up to 60 s after the 12
    # actors were back, so the loss included; the snapshots' stall is only printed (it is
    # bounded below by their spacing, 10 s on a busy machine)
    longest = LOSS["longest_wait_s"]
    assert longest is not None, "the learner published no longest_batch_wait_s"
    assert longest <= 10.0, (
        f"the learner waited {longest:.1f} s for one batch (before the loss: "
        f"{LOSS['longest_wait_before_s']}); snapshots: {LOSS['stall_s']:.1f} s without an update"
    )
    assert LOSS["rise_after"] > 0, "no update in the 60 s after 12 actors were back"


def test_node_3_back_ready_and_no_actor_id_twice(swarm: Swarm) -> None:
    n3 = swarm.nodes[3]
    t0 = time.monotonic()
    n3.link(up=True)  # the cable back, then the machine powered on: its dockerd clears the
    n3.start_daemon()  # containers its last run left (all dead) and rejoins the swarm
    wait_for(lambda: swarm.nodes.node_states().get("n3") == "ready", 180, "n3 ready", 1.0)
    figure("node_back_to_ready_s", round(time.monotonic() - t0, 1))
    time.sleep(20)  # time for any stale task of n3 to show up, were there one
    hostnames: list[str] = []
    for node in swarm.nodes.nodes:
        ids = node.docker(
            "ps", "-q", "--filter", f"label=com.docker.swarm.service.name={STACK}_actor"
        ).stdout.split()
        if ids:
            out = node.docker("inspect", "-f", "{{.Config.Hostname}}", *ids).stdout
            hostnames += out.split()
    assert len(hostnames) == ACTORS and len(set(hostnames)) == ACTORS, hostnames
    snap = swarm.snapshot()
    alive = swarm.members("actor", snap)
    assert sorted(alive) == sorted(f"actor-{h}" for h in hostnames), (alive.keys(), hostnames)
    rejects = swarm.one("replay", snap).get("replay/rejects") or {}
    figure("replay_rejects", rejects)
    assert rejects.get("sender_mismatch", 0) == 0, rejects
    figure("actors_per_node_after_back", {n: len(swarm.running_tasks(n)) for n in ("n2", "n3")})


def _learner_containers(swarm: Swarm) -> list[str]:
    out = swarm.manager.docker(
        "ps",
        "-a",
        "--filter",
        f"label=com.docker.swarm.service.name={STACK}_learner",
        "--format",
        "{{.ID}}|{{.Status}}",
    ).stdout
    return [line for line in out.splitlines() if line.strip()]


def test_the_learner_ends_at_its_budget_and_stays_down(swarm: Swarm) -> None:
    # The budget moved to the step the learner has reached (a user shortening a run): the task
    # restarts with it, resumes from the checkpoint it wrote at SIGTERM (that step or later),
    # finds its budget trained and exits 0. Not a few more updates: after test_node_3_lost the
    # learner may not be updating at all (test_the_learner_never_waited...).
    swarm.budget = swarm.one("learner")["learner/learner_steps"]
    swarm.docker(
        "service",
        "update",
        "--detach",
        "--env-add",
        f"FUSION_LEARNER__TOTAL_UPDATES={swarm.budget}",
        f"{STACK}_learner",
    )
    t0 = time.monotonic()

    def finished() -> str | None:
        out = swarm.docker(
            "service", "ps", f"{STACK}_learner", "--format", "{{.DesiredState}}|{{.CurrentState}}"
        ).stdout
        rows = out.splitlines()
        return rows[0] if rows and rows[0].startswith("Shutdown|Complete") else None

    wait_for(finished, 300, f"the learner's budget of {swarm.budget}", 5.0)
    figure("budget_moved_to_learner_done_s", round(time.monotonic() - t0, 1))
    time.sleep(20)  # on-failure: an exit 0 is final
    assert swarm.replicas()[f"{STACK}_learner"] == "0/1", swarm.replicas()
    rows = _learner_containers(swarm)
    assert not [r for r in rows if "|Up" in r], rows
    assert any("|Exited (0)" in r for r in rows), rows
    # the policy and summary.json on the learner's volume, on the core node
    out = swarm.manager.docker(
        "run",
        "--rm",
        "-v",
        f"{STACK}_learner-checkpoints:/c:ro",
        "--entrypoint",
        "sh",
        IMAGE,
        "-c",
        "ls /c && cat /c/summary.json",
    ).stdout
    listing, _, body = out.partition("{")
    assert "policy.safetensors" in listing.split(), listing
    summary = json.loads("{" + body)
    assert summary["ended_by"] == "budget" and summary["learner_steps"] >= swarm.budget, summary
    figure("learner_final_step", summary["learner_steps"])
    # the password came from its secret file; the summary redacts both settings
    zenoh = summary["settings"]["zenoh"]
    assert zenoh["password"] in (None, "<redacted>"), zenoh
    assert zenoh["password_file"] == "<redacted>", zenoh
    assert swarm.passwords["FUSIONRL_LEARNER_PASSWORD"] not in out


def test_stack_rm_and_teardown_leave_nothing(swarm: Swarm) -> None:
    swarm.docker("stack", "rm", STACK)
    label = f"label=com.docker.stack.namespace={STACK}"

    def gone() -> bool:
        for node in swarm.nodes.nodes:
            if node.docker("ps", "-aq", "--filter", label).stdout.split():
                return False
            nets = node.docker("network", "ls", "--format", "{{.Name}}").stdout.split()
            if any(n.startswith(f"{STACK}_") for n in nets):
                return False
        return True

    wait_for(gone, 180, "the stack's containers and networks gone", 2.0)
    for node in swarm.nodes.nodes:
        vols = node.docker("volume", "ls", "-q").stdout.split()
        if vols:
            node.docker("volume", "rm", *vols)
        assert not node.docker("volume", "ls", "-q").stdout.split()
        assert not node.docker("ps", "-aq").stdout.split()
    swarm.docker("secret", "rm", *(f"fusionrl_{r}_password" for r in ROLES))
    assert not swarm.docker("secret", "ls", "-q").stdout.split()
    swarm.nodes.teardown()
    assert swarm.nodes.leftovers() == []
    # the host's own engine and network were not touched
    links = sh("ip", "-o", "addr", "show").stdout
    assert HOST_ADDR not in links
