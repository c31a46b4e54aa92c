"""The local supervisor of `fusion train`: one machine, every role a child process.

:func:`run_local` starts a ``fusion router`` on loopback, then the replay, the learner and N
actors, each in its own process group with its log under ``runs/<run>/logs/``. It restarts a
crashed child with exponential backoff (the learner and the replay resume from their checkpoint
or snapshot: that is their job, the supervisor only starts them again with the same folders),
serves ``control/actors`` so ``fusion scale actors N`` changes the number of actors while the
learner keeps going, and ends when the learner reaches its budget, at the wall limit, or on
SIGINT/SIGTERM. Whatever happens, the ``finally`` stops every child in :data:`STOP_ORDER`.

Every child reads the same settings: the resolved :class:`Settings` are written once to
``runs/<run>/config.toml`` and passed as ``--config`` (see :mod:`fusionrl.app.children`).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fusionrl.app.children import (
    Backoff,
    Child,
    ClusterError,
    CpuLedger,
    RoleCommands,
    child_env,
    plan_scaling,
    stop_children,
    write_settings,
)
from fusionrl.app.control import ActorControl
from fusionrl.core.config import Settings
from fusionrl.core.keys import Keys
from fusionrl.core.net import free_port, port_busy, wait_port
from fusionrl.core.spec import BEST_POLICY_FILE, POLICY_FILE

__all__ = [
    "ClusterStatus",
    "RunResult",
    "StatsTracker",
    "prepare_run",
    "run_local",
]

# Actors first (nothing more to insert), then the learner (checkpoint), the replay (snapshot),
# and the router last so nobody loses its link while shutting down.
STOP_ORDER = ("actor", "evaluator", "learner", "replay", "router")
CRITICAL_ROLES = ("router", "replay", "learner")
TICK_S = 0.2
# Typer's (and our CLIs') exit status for a bad option or setting.
USAGE_EXIT = 2
RUN_SUBDIRS = ("logs", "checkpoints", "snapshots", "tensorboard", "plots")

# Stats keys the supervisor reads (glossary: docs/stats.md).
LEARNER_STEPS = "learner/learner_steps"
ENV_STEPS = "actor/env_steps"
ENV_STEPS_PER_S = "actor/env_steps_per_s"


@dataclass
class ClusterStatus:
    """What the progress bar shows; built every tick by the supervisor."""

    elapsed_s: float
    learner_steps: int
    total_updates: int
    updates_per_s: float | None
    loss: float | None
    avg_max_q: float | None
    replay_size: int | None
    env_steps: int
    env_steps_per_s: float | None
    actors_target: int
    actors_running: int
    restarts: int


@dataclass
class RunResult:
    """How a local run ended, for the summary."""

    reason: str  # budget | learner-exit | wall-limit | interrupted
    wall_s: float
    learner_steps: int
    env_steps: int
    restarts: dict[str, int]
    exit_codes: dict[str, int | None]
    policy_path: Path | None
    stats_path: Path
    endpoint: str
    # the weights the evaluator scored best on its own starts (the run's policy), if it ran
    best_path: Path | None = None
    # CPU seconds by child name (the supervisor's own as "supervisor"), and the machine's busy
    # and elapsed CPU seconds over the run (fusionrl.app.children.CpuLedger)
    cpu_s: dict[str, float] = field(default_factory=dict)
    host_cpu: dict[str, float] | None = None


class StatsTracker:
    """Follows ``stats/**`` of the run: the newest record of every member, env steps summed over
    actor processes (a restarted actor counts from 0 again under a new pid), and every record
    appended to ``stats.jsonl`` for the summary's plots."""

    def __init__(self, keys: Keys, stats_path: Path) -> None:
        self._keys = keys
        self._lock = threading.Lock()
        self.latest: dict[tuple[str, str], dict[str, Any]] = {}
        self._env_steps: dict[tuple[str, int], int] = {}
        self._file = open(stats_path, "a")  # noqa: SIM115 - closed in close()

    def on_sample(self, sample: Any) -> None:
        try:
            role, ident = self._keys.parse_role_id(str(sample.key_expr))
            record = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return
        if not isinstance(record, dict):
            return
        record.setdefault("time_s", time.time())
        with self._lock:
            self.latest[(role, ident)] = record
            if role == "actor" and isinstance(record.get(ENV_STEPS), int | float):
                self._env_steps[(ident, int(record.get("pid", 0)))] = int(record[ENV_STEPS])
            if not self._file.closed:
                self._file.write(json.dumps({"role": role, "id": ident, **record}) + "\n")
                self._file.flush()

    def records(self, role: str) -> list[dict[str, Any]]:
        with self._lock:
            return [r for (ro, _), r in self.latest.items() if ro == role]

    def learner_steps(self) -> int:
        steps = [r.get(LEARNER_STEPS) for r in self.records("learner")]
        return int(max((s for s in steps if isinstance(s, int | float)), default=0))

    def env_steps(self) -> int:
        with self._lock:
            return sum(self._env_steps.values())

    def close(self) -> None:
        with self._lock:
            self._file.close()


def prepare_run(settings: Settings, *, run_dir: Path, endpoint: str) -> tuple[Settings, Path]:
    """Create the run folder and write ``config.toml``: the settings every child reads, with the
    router endpoint and the run's checkpoint, snapshot and TensorBoard folders filled in."""
    run_dir = run_dir.resolve()
    for sub in RUN_SUBDIRS:
        (run_dir / sub).mkdir(parents=True, exist_ok=True)
    resolved = settings.model_copy(
        update={
            "zenoh": settings.zenoh.model_copy(
                update={"connect": (endpoint,), "listen": (), "mode": "client"}
            ),
            "learner": settings.learner.model_copy(
                update={
                    "checkpoint_dir": str(run_dir / "checkpoints"),
                    "tensorboard_dir": str(run_dir / "tensorboard"),
                }
            ),
            "replay": settings.replay.model_copy(
                update={"snapshot_dir": str(run_dir / "snapshots")}
            ),
        }
    )
    config_path = run_dir / "config.toml"
    write_settings(resolved, config_path)
    (run_dir / "endpoint").write_text(endpoint + "\n")
    return resolved, config_path


def _pick_endpoint(port: int) -> str:
    if port == 0 or port_busy(port):
        port = free_port()
    return f"tcp/127.0.0.1:{port}"


class _Signals:
    """SIGINT/SIGTERM set ``stop``; a second one asks for a hurried stop. Main thread only."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.hurry = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, *_: Any) -> None:
        if self.stop.is_set():
            self.hurry = True
        self.stop.set()

    def __exit__(self, *_: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def run_local(
    settings: Settings,
    *,
    run_dir: Path,
    commands: Callable[[Path, str, Path], RoleCommands] = RoleCommands,
    on_status: Callable[[ClusterStatus], None] | None = None,
    stop: threading.Event | None = None,
    log: Callable[[str], None] = lambda _msg: None,
) -> RunResult:
    """Run one local training job to its end; every child is stopped when this returns or raises.

    ``commands`` builds the children's argv from (config path, run name, run dir): the default
    runs the real roles, tests pass fakes. ``log`` receives one line per lifecycle event.
    """
    from fusionrl.core.session import open_session
    from fusionrl.core.stats import Announcer, host_cpu_seconds, process_cpu_seconds

    t0 = time.monotonic()
    cfg = settings.cluster
    stop = stop or threading.Event()
    endpoint = _pick_endpoint(cfg.router_port)
    settings, config_path = prepare_run(settings, run_dir=run_dir, endpoint=endpoint)
    cmds = commands(config_path, settings.zenoh.run, run_dir)
    keys = Keys(settings.zenoh.run)
    port = int(endpoint.rsplit(":", 1)[1])
    logs = run_dir / "logs"
    children: dict[str, Child] = {}
    control = ActorControl(cfg.actors, keys, max_actors=cfg.max_actors)
    tracker = StatsTracker(keys, run_dir / "stats.jsonl")
    cpu = CpuLedger(process_cpu_seconds, host_cpu_seconds)
    reason = "interrupted"

    def cpu_seconds() -> dict[str, float]:
        for c in children.values():
            cpu.observe(c.name, c.pid)
        cpu.observe_host()
        return {**cpu.totals(), "supervisor": round(time.process_time(), 2)}

    def make(name: str, role: str, argv: list[str], index: int | None = None) -> Child:
        backoff = Backoff(cfg.restart_backoff_s, cfg.restart_backoff_max_s, cfg.healthy_after_s)
        threads = None if role == "learner" else 1  # the learner sets its own (learner.threads)
        child = Child(
            name, role, argv, logs / f"{name}.log", backoff, child_env(threads=threads), index
        )
        children[name] = child
        child.start()
        log(f"started {name} (pid {child.pid})")
        return child

    def actors() -> dict[int, Child]:
        return {
            c.index: c
            for c in children.values()
            if c.role == "actor" and not c.retiring and c.index is not None
        }

    with contextlib.ExitStack() as stack, _Signals(stop) as sigs:
        try:
            router = make("router", "router", cmds.router(endpoint))
            try:
                wait_port(port, cfg.startup_timeout_s, alive=router.running)
            except (TimeoutError, ChildProcessError) as exc:
                raise ClusterError(f"the router: {exc}") from exc
            session = stack.enter_context(open_session(settings.zenoh))
            subs: list[Any] = [
                session.declare_subscriber(keys.stats_all, tracker.on_sample),
                session.declare_queryable(keys.control_actors, control.on_query),
                session.liveliness().declare_subscriber(
                    keys.alive_all, control.on_alive, history=True
                ),
            ]
            announcer = Announcer(session, keys, role="supervisor", ident="local")
            make("replay", "replay", cmds.replay(endpoint))
            make("learner", "learner", cmds.learner(endpoint))
            for i in range(cfg.actors):
                make(f"actor-{i}", "actor", cmds.actor(endpoint, i), i)
            if cfg.evaluator:
                make("evaluator", "evaluator", cmds.evaluator(endpoint))
            budget_seen_at: float | None = None
            while not stop.wait(TICK_S):
                now = time.monotonic()
                ended = _reap(children, cfg.max_consecutive_crashes, log)
                if "learner" in ended:
                    steps = tracker.learner_steps()
                    reason = "budget" if steps >= settings.learner.total_updates else "learner-exit"
                    break
                _restart_due(children, now, log)
                _apply_scaling(
                    children,
                    actors,
                    control.describe()["target"],
                    log,
                    start=lambda i: make(f"actor-{i}", "actor", cmds.actor(endpoint, i), i),
                )
                control.set_running(sorted(c.name for c in actors().values()))
                if tracker.learner_steps() >= settings.learner.total_updates:
                    budget_seen_at = budget_seen_at or now
                    if now - budget_seen_at >= cfg.budget_grace_s:
                        reason = "budget"
                        break
                if cfg.wall_limit_s is not None and now - t0 >= cfg.wall_limit_s:
                    reason = "wall-limit"
                    log(f"wall limit of {cfg.wall_limit_s} s reached")
                    break
                status = _status(settings, tracker, control, children, now - t0)
                used = cpu_seconds()
                if announcer.due(cfg.stats_period_s):
                    host = cpu.host() or {}
                    announcer.publish(
                        {
                            "supervisor/actors_target": status.actors_target,
                            "supervisor/actors_running": status.actors_running,
                            "supervisor/restarts": status.restarts,
                            "supervisor/uptime_s": round(now - t0, 1),
                            **{f"supervisor/cpu_s[{k}]": v for k, v in used.items()},
                            "supervisor/host_busy_s": host.get("busy_s"),
                            "supervisor/host_capacity_s": host.get("capacity_s"),
                        }
                    )
                if on_status is not None:
                    on_status(status)
            announcer.close()
            for sub in subs:
                sub.undeclare()
        finally:
            timeout_s = 3.0 if sigs.hurry else cfg.stop_timeout_s
            exit_codes: dict[str, int | None] = {}
            for role in STOP_ORDER:
                if role == "router":
                    stack.close()  # close our zenoh session while the router is still up
                group = [c for c in children.values() if c.role == role]
                exit_codes.update(
                    stop_children(group, timeout_s=timeout_s, hurry=lambda: sigs.hurry)
                )
                for c in group:
                    if c.proc is not None:
                        log(f"stopped {c.name} (exit {c.last_rc})")
            tracker.close()
    # The learner keeps its newest published weights there (fusionrl/learner/learner.py,
    # POLICY_FILE).
    policy = run_dir / "checkpoints" / POLICY_FILE
    policy_path = policy if policy.is_file() else None
    best = run_dir / "checkpoints" / BEST_POLICY_FILE
    return RunResult(
        best_path=best if best.is_file() else None,
        reason=reason,
        wall_s=time.monotonic() - t0,
        learner_steps=tracker.learner_steps(),
        env_steps=tracker.env_steps(),
        restarts={c.name: c.restarts for c in children.values()},
        exit_codes=exit_codes,
        policy_path=policy_path,
        stats_path=run_dir / "stats.jsonl",
        endpoint=endpoint,
        cpu_s={**cpu.totals(), "supervisor": round(time.process_time(), 2)},
        host_cpu=cpu.host(),
    )


def _restart_due(children: dict[str, Child], now: float, log: Callable[[str], None]) -> None:
    """Start again every crashed child whose backoff has passed."""
    for child in list(children.values()):
        if child.restart_at is not None and child.restart_at <= now and not child.running():
            child.restarts += 1
            child.start()
            log(f"restarted {child.name} (pid {child.pid}, restart #{child.restarts})")


def _apply_scaling(
    children: dict[str, Child],
    actors: Callable[[], dict[int, Child]],
    target: int,
    log: Callable[[str], None],
    *,
    start: Callable[[int], Child],
) -> None:
    """Retire and start actors until ``target`` run (``fusion scale actors N``)."""
    to_start, to_stop = plan_scaling(actors(), target)
    for i in to_stop:
        child = actors()[i]
        child.retiring = True
        if child.running():
            child.signal_group(signal.SIGTERM)
            log(f"retiring {child.name}")
        else:  # crashed and waiting for its restart: just forget it
            child.close_log()
            del children[child.name]
    for i in to_start:
        old = children.get(f"actor-{i}")
        if old is not None and old.running():
            continue  # still retiring; start it once it is gone
        start(i)


def _reap(children: dict[str, Child], max_crashes: int, log: Callable[[str], None]) -> set[str]:
    """Handle children that exited: retired actors are dropped, crashed ones get a restart time.
    Returns the names that ended the run (the learner exiting 0: its budget is done)."""
    ended: set[str] = set()
    now = time.monotonic()
    for name, child in list(children.items()):
        if child.restart_at is not None or child.proc is None:
            continue
        rc = child.poll()
        if rc is None:
            continue
        child.last_rc = rc
        if child.retiring:
            child.close_log()
            del children[name]
            log(f"{name} left (exit {rc})")
            continue
        if child.role == "learner" and rc == 0:
            ended.add(name)
            log("learner exited 0: budget done")
            continue
        if rc == USAGE_EXIT:  # a bad setting or argument: a restart would fail the same way
            raise ClusterError(
                f"{name} exited {rc} (a usage or configuration error); the end of "
                f"{child.log_path}:\n{child.log_tail()}"
            )
        delay = child.backoff.next_delay_s(now - child.started_at)
        if child.role in CRITICAL_ROLES and child.backoff.crashes_in_row > max_crashes:
            raise ClusterError(
                f"{name} crashed {child.backoff.crashes_in_row} times in a row (last exit {rc}); "
                f"the end of {child.log_path}:\n{child.log_tail()}"
            )
        child.signal_group(signal.SIGKILL)  # helpers the crashed child left behind
        child.restart_at = now + delay
        log(f"{name} exited {rc}; restarting in {delay:.1f} s")
    return ended


def _number(record: dict[str, Any] | None, key: str) -> float | None:
    v = (record or {}).get(key)
    return float(v) if isinstance(v, int | float) else None


def _status(
    settings: Settings,
    tracker: StatsTracker,
    control: ActorControl,
    children: dict[str, Child],
    elapsed_s: float,
) -> ClusterStatus:
    learner = max(tracker.records("learner"), key=lambda r: r.get("time_s", 0), default=None)
    replay = max(tracker.records("replay"), key=lambda r: r.get("time_s", 0), default=None)
    fresh = time.time() - 5.0
    rates = [
        _number(r, ENV_STEPS_PER_S) for r in tracker.records("actor") if r.get("time_s", 0) >= fresh
    ]
    rate_values = [r for r in rates if r is not None]
    size = _number(replay, "replay/size")
    described = control.describe()
    return ClusterStatus(
        elapsed_s=elapsed_s,
        learner_steps=tracker.learner_steps(),
        total_updates=settings.learner.total_updates,
        updates_per_s=_number(learner, "learner/updates_per_s"),
        loss=_number(learner, "learner/loss"),
        avg_max_q=_number(learner, "learner/avg_max_q"),
        replay_size=int(size) if size is not None else None,
        env_steps=tracker.env_steps(),
        env_steps_per_s=sum(rate_values) if rate_values else None,
        actors_target=described["target"],
        actors_running=described["running"],
        restarts=sum(c.restarts for c in children.values()),
    )
