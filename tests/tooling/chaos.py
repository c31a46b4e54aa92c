"""The fault suite: faults against a real `fusion train` run (docs/reliability.md). Test
tooling, not part of the wheel: ``scripts/chaos.sh`` runs the long version
(``python tests/tooling/chaos.py --help`` for its options), tests/integration/test_chaos.py the
short one.

:func:`run_chaos` starts ``fusion train`` with a small budget and, at random learner steps, does
one fault at a time, then checks what must hold before it goes on:

* ``kill_replay``: the replay is frozen (SIGSTOP) so no ack can leave it, the actors' stats say
  how many transitions were acknowledged, then SIGKILL. The restarted replay's pool (its start
  line, after snapshot and log) must hold at least every acknowledged transition and at least
  what the dead replay last reported. ``corrupt_snapshot`` does the same after cutting the newest
  snapshot's first array file in half: the replay must fall back to the older one and the log.
* ``kill_learner``: frozen, its newest checkpoint noted, SIGKILL; the new learner must resume at
  exactly that step (``learner/resumed_from_step``) and publish a weights version at least the
  dead one's. ``corrupt_checkpoint`` cuts the newest checkpoint's tensors first: the learner must
  resume at the one before.
* ``kill_actor``: SIGKILL of one actor; a new process of that id must report. What it held
  unacknowledged is lost and was counted in its last record (reported).
* ``restart_router``: SIGKILL of the router; the supervisor starts it again on the same port and
  the learner must advance again.
* ``full_disk`` (only where a tmpfs can be mounted on the run's snapshot folder, as root): the
  tmpfs is filled; the replay must keep serving and count failed log appends; then it is freed and
  a snapshot must land before the next fault.

At the end: ``fusion train`` exits 0 with ``ended_by = budget``; every learner record's weights
version only rose; the replay refused nothing but duplicates (the resends); the final pool holds
at least every acknowledged transition. A failure raises :class:`ChaosError` naming the
invariant. Processes are found by their command line in /proc (this run's name), and only those
of the run this function started are signalled.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.command import fusion_argv

__all__ = ["FAULTS", "ChaosError", "ChaosReport", "main", "run_chaos"]

FAULTS = (
    "kill_replay",
    "corrupt_snapshot",
    "kill_learner",
    "corrupt_checkpoint",
    "kill_actor",
    "restart_router",
    "full_disk",
)

# A small, quick run: two actors of 4 arenas, frequent snapshots and checkpoints, restarts
# after 0.5 s, and enough patience for many crashes in a row (each fault is one). (A smaller
# samples_per_insert_tolerance, to slow the learner's start, deadlocked it with the actors'
# pacing: keep the recipe's.)
CONFIG = """
[replay]
capacity = {capacity}
min_size_to_sample = 200
snapshot_period_s = 3.0
snapshots_kept = 2

[learner]
total_updates = {updates}
threads = 1
publish_period_updates = 20
checkpoint_period_s = 2.0
checkpoint_keep = 3

[actor]
num_envs = 4
publish_batch = 64
warmup_env_steps = 400
weights_wait_s = 3.0

[cluster]
actors = 2
router_port = 0
evaluate = false
evaluator = false
restart_backoff_s = 0.5
restart_backoff_max_s = 2.0
healthy_after_s = 3.0
max_consecutive_crashes = 50
stop_timeout_s = 20.0
"""

_START_LINE = re.compile(rb"replay \S+: run \S+, capacity \d+, size (\d+),")


class ChaosError(AssertionError):
    """An invariant of the fault suite did not hold; the message says which and the numbers."""


@dataclass
class ChaosReport:
    run_dir: Path
    faults: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    ended_by: str | None = None
    learner_steps: int = 0
    final_pool: int = 0
    acked_transitions: int = 0
    lost_unacked_messages: int = 0  # held by killed actors, counted in their last records
    full_disk: str = "not asked"

    def as_dict(self) -> dict[str, Any]:
        return {
            "run_dir": str(self.run_dir),
            "wall_s": round(self.wall_s, 1),
            "ended_by": self.ended_by,
            "learner_steps": self.learner_steps,
            "final_pool": self.final_pool,
            "acked_transitions": self.acked_transitions,
            "lost_unacked_messages": self.lost_unacked_messages,
            "full_disk": self.full_disk,
            "faults": self.faults,
        }


class _Stats:
    """Follows ``runs/<run>/stats.jsonl`` (the supervisor appends every record it hears)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self.history: list[dict[str, Any]] = []
        self.latest: dict[tuple[str, str, int], dict[str, Any]] = {}  # (role, id, pid)

    def poll(self) -> None:
        if not self.path.is_file():
            return
        with open(self.path, "rb") as f:
            f.seek(self._offset)
            chunk = f.read()
        end = chunk.rfind(b"\n") + 1
        self._offset += end
        for line in chunk[:end].splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            self.history.append(rec)
            self.latest[(rec.get("role", ""), rec.get("id", ""), int(rec.get("pid", 0)))] = rec

    def newest(self, role: str, ident: str | None = None) -> dict[str, Any] | None:
        self.poll()
        found = [r for (ro, i, _), r in self.latest.items() if ro == role and ident in (None, i)]
        return max(found, key=lambda r: r.get("time_s", 0), default=None)

    def acked_transitions(self) -> int:
        """Transitions acknowledged to every actor process so far (the dead ones' last word)."""
        self.poll()
        return sum(
            int(r.get("actor/insert_acked_transitions", 0))
            for (role, _, _), r in self.latest.items()
            if role == "actor"
        )


def _pids(run: str, role: str, ident: str | None = None) -> list[int]:
    """Processes of this run's ``role`` (``python -m fusionrl <role> --run <run> ...``)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        try:
            i = argv.index(b"fusionrl")
        except ValueError:
            continue
        tail = [a.decode(errors="replace") for a in argv[i + 1 :]]
        if tail[:3] != [role, "--run", run]:
            continue
        if ident is not None and ident not in tail:
            continue
        found.append(int(entry.name))
    return found


def _one_pid(run: str, role: str, ident: str | None = None, timeout_s: float = 60.0) -> int:
    pid = _wait(f"a {role} process", lambda: _pids(run, role, ident), timeout_s)
    return int(pid[0])


def _wait(what: str, cond: Callable[[], Any], timeout_s: float, period_s: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := cond():
            return value
        time.sleep(period_s)
    raise ChaosError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _signal(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, sig)


def _new_record(stats: _Stats, role: str, ident: str, old_pid: int, after_s: float) -> Any:
    def fresh() -> dict[str, Any] | None:
        rec = stats.newest(role, ident)
        if rec and int(rec.get("pid", 0)) != old_pid and rec.get("time_s", 0) > after_s:
            return rec
        return None

    return fresh


def _snapshots(folder: Path) -> list[Path]:
    from fusionrl.replay.snapshot import complete_snapshots

    return list(reversed(complete_snapshots(folder))) if folder.is_dir() else []  # oldest first


@dataclass
class _Run:
    run: str
    run_dir: Path
    stats: _Stats
    rng: random.Random
    log: Callable[[str], None]
    report: ChaosReport
    tmpfs: Path | None = None
    damaged: set[str] = field(default_factory=set)  # checkpoints this suite corrupted


def _kill_replay(r: _Run, *, corrupt: bool) -> dict[str, Any]:
    pid = _one_pid(r.run, "replay")
    before = r.stats.newest("replay")
    _signal(pid, signal.SIGSTOP)  # frozen: no ack leaves it any more
    time.sleep(1.6)  # every actor publishes a record after its last ack (1 s period)
    acked = r.stats.acked_transitions()
    detail: dict[str, Any] = {"acked_before": acked}
    snap_dir = r.run_dir / "snapshots"
    if corrupt:
        snaps = _snapshots(snap_dir)
        if snaps:
            newest = snaps[-1]
            victim = sorted(newest.glob("*.npy"))[0]
            with open(victim, "r+b") as f:
                f.truncate(max(0, victim.stat().st_size // 2))
            detail["corrupted"] = newest.name
            # earlier damaged ones were set aside by the replay (damaged-<name>)
            detail["expect_from"] = snaps[-2].name if len(snaps) > 1 else None
    log_path = r.run_dir / "logs" / "replay.log"
    offset = log_path.stat().st_size if log_path.is_file() else 0
    t_kill = time.time()
    _signal(pid, signal.SIGKILL)
    start = _wait("the restarted replay's start line", lambda: _start_size(log_path, offset), 90)
    rec = _wait(
        "the restarted replay's stats", _new_record(r.stats, "replay", "replay", pid, t_kill), 60
    )
    detail.update(restored=start, recovered_s=round(time.time() - t_kill, 1))
    reported = int((before or {}).get("replay/inserted_transitions", 0))
    if start < acked:
        raise ChaosError(
            f"replay restored {start} transitions, fewer than the {acked} acknowledged"
        )
    if start < reported:
        raise ChaosError(
            f"replay restored {start} transitions, its predecessor reported {reported}"
        )
    if corrupt and "corrupted" in detail:
        got = rec.get("replay/restored_from") or None
        want = detail["expect_from"]
        if (Path(got).name if got else None) != want:
            raise ChaosError(
                f"after corrupting {detail['corrupted']} the replay restored {got}, not {want}"
            )
    return detail


def _start_size(log_path: Path, offset: int) -> int | None:
    try:
        with open(log_path, "rb") as f:
            f.seek(offset)
            found = _START_LINE.findall(f.read())
    except OSError:
        return None
    return int(found[-1]) if found else None


def _kill_learner(r: _Run, *, corrupt: bool) -> dict[str, Any]:
    from fusionrl.learner.checkpoint import list_checkpoints

    pid = _one_pid(r.run, "learner")
    _signal(pid, signal.SIGSTOP)  # frozen: it writes no checkpoint now
    ckpt_dir = r.run_dir / "checkpoints"
    ckpts = [p for p in list_checkpoints(ckpt_dir) if p.name not in r.damaged]
    before = r.stats.newest("learner")
    version = int((before or {}).get("learner/weights_version", 0))
    detail: dict[str, Any] = {"version_before": version}
    if corrupt and len(ckpts) >= 2:
        victim = ckpts[-1] / "tensors.safetensors"
        with open(victim, "r+b") as f:
            f.truncate(victim.stat().st_size // 2)
        detail["corrupted"] = ckpts[-1].name
        r.damaged.add(ckpts[-1].name)
        ckpts = ckpts[:-1]
    expect = int(ckpts[-1].name.split("-")[1]) if ckpts else None
    detail["expect_step"] = expect
    t_kill = time.time()
    _signal(pid, signal.SIGKILL)
    rec = _wait(
        "the restarted learner's stats", _new_record(r.stats, "learner", "learner", pid, t_kill), 90
    )
    detail["recovered_s"] = round(time.time() - t_kill, 1)
    got = rec.get("learner/resumed_from_step")
    if got != expect:
        raise ChaosError(
            f"the learner resumed from step {got}, its last good checkpoint is {expect}"
        )
    rec = _wait(
        "a weights version from the new learner",
        lambda: (x := r.stats.newest("learner")) and x.get("learner/weights_version", 0) > 0 and x,
        60,
    )
    if int(rec["learner/weights_version"]) < version:
        raise ChaosError(f"weights version fell from {version} to {rec['learner/weights_version']}")
    return detail


def _kill_actor(r: _Run) -> dict[str, Any]:
    ident = f"actor-{r.rng.randrange(2)}"
    pid = _one_pid(r.run, "actor", ident)
    last = r.stats.newest("actor", ident) or {}
    held = int(last.get("actor/insert_unacked_messages", 0)) + int(
        last.get("actor/insert_queue_messages", 0)
    )
    t_kill = time.time()
    _signal(pid, signal.SIGKILL)
    _wait(f"a new {ident}", _new_record(r.stats, "actor", ident, pid, t_kill), 90)
    r.report.lost_unacked_messages += held
    return {"actor": ident, "held_unacked": held, "recovered_s": round(time.time() - t_kill, 1)}


def _restart_router(r: _Run) -> dict[str, Any]:
    pid = _one_pid(r.run, "router")
    steps = int((r.stats.newest("learner") or {}).get("learner/learner_steps", 0))
    t_kill = time.time()
    _signal(pid, signal.SIGKILL)
    _wait("a new router", lambda: [p for p in _pids(r.run, "router") if p != pid], 60)

    def advanced() -> bool:
        rec = r.stats.newest("learner") or {}
        return rec.get("time_s", 0) > t_kill and int(rec.get("learner/learner_steps", 0)) > steps

    _wait("the learner to advance after the router came back", advanced, 90)
    return {"recovered_s": round(time.time() - t_kill, 1)}


def _full_disk(r: _Run) -> dict[str, Any]:
    if r.tmpfs is None:
        return {"skipped": r.report.full_disk}
    pid = _one_pid(r.run, "replay")
    errors0 = int((r.stats.newest("replay") or {}).get("replay/log_write_errors", 0))
    filler = r.tmpfs / "filler"
    with open(filler, "wb") as f, contextlib.suppress(OSError):  # until ENOSPC
        while True:
            f.write(b"\0" * (1 << 20))
            f.flush()
    rec = _wait(
        "the replay to count a failed log append",
        lambda: (
            (x := r.stats.newest("replay"))
            and int(x.get("replay/log_write_errors", 0)) > errors0
            and x
        ),
        60,
    )
    if pid not in _pids(r.run, "replay"):
        raise ChaosError("the replay died of a full disk")
    n0 = len(_snapshots(r.run_dir / "snapshots"))
    newest0 = _snapshots(r.run_dir / "snapshots")[-1:]
    filler.unlink()
    _wait(
        "a snapshot after the disk was freed",
        lambda: _snapshots(r.run_dir / "snapshots")[-1:] != newest0,
        60,
    )
    return {
        "log_write_errors": int(rec["replay/log_write_errors"]) - errors0,
        "snapshots_before": n0,
    }


def _mount_tmpfs(folder: Path, size_mb: int) -> str | None:
    """Mount a tmpfs of ``size_mb`` on ``folder``; None when done, else why not."""
    if os.geteuid() != 0:
        return "not root: cannot mount a tmpfs for the full-disk case"
    folder.mkdir(parents=True, exist_ok=True)
    out = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(folder)],
        capture_output=True,
        text=True,
    )
    return None if out.returncode == 0 else f"mount -t tmpfs failed: {out.stderr.strip()}"


def run_chaos(
    *,
    runs_dir: Path,
    faults: Sequence[str],
    updates: int,
    seed: int = 0,
    run: str | None = None,
    tmpfs_mb: int | None = None,
    in_process: bool = False,
    log: Callable[[str], None] = lambda _msg: None,
) -> ChaosReport:
    """Run ``fusion train`` with ``updates`` and do ``faults`` in order at random learner steps
    between 5 % and 35 % of the budget (the rest leaves time to recover: the learner ran at
    25-150 updates/s here, with its first ~600 updates unthrottled by the limiter); raise
    :class:`ChaosError` when an invariant fails.

    ``in_process``: the supervisor (:func:`fusionrl.app.supervisor.run_local`, what ``fusion train``
    runs) in a thread of this process instead of the ``fusion train`` command, which after the
    budget also records an episode and plots (~20 s here): the short suite of ``make test``."""
    unknown = [f for f in faults if f not in FAULTS]
    if unknown:
        raise ValueError(f"unknown faults {unknown}; known: {', '.join(FAULTS)}")
    rng = random.Random(seed)
    run = run or f"chaos-{seed}-{os.getpid()}"
    run_dir = Path(runs_dir).resolve() / run
    report = ChaosReport(run_dir=run_dir)
    tmpfs = None
    # The pool grows ~8 transitions an update (2 actors x 4 env steps, the recipe's pacing);
    # the folder holds two snapshots, the log and a snapshot being written, ~1.6 KB each.
    expected = 10 * updates + 10_000
    tmpfs_mb = tmpfs_mb or max(64, 4 * 1600 * expected // 1_000_000)
    if "full_disk" in faults:
        why = _mount_tmpfs(run_dir / "snapshots", tmpfs_mb)
        report.full_disk = why or f"tmpfs of {tmpfs_mb} MB on the snapshot folder"
        tmpfs = None if why else run_dir / "snapshots"
    config = run_dir.parent / f"{run}.toml"
    config.parent.mkdir(parents=True, exist_ok=True)
    config.write_text(CONFIG.format(updates=updates, capacity=2 * expected))
    steps_at = sorted(rng.uniform(0.05, 0.35) * updates for _ in faults)
    t0 = time.monotonic()
    train = _Train(run, config, run_dir, in_process=in_process)
    stats = _Stats(run_dir / "stats.jsonl")
    r = _Run(run, run_dir, stats, rng, log, report, tmpfs)
    try:
        for name, at in zip(faults, steps_at, strict=True):
            _wait(f"learner step {at:.0f} before {name}", _reached(stats, train, at), 600, 0.2)
            if not train.alive():
                raise ChaosError(f"the run ended ({train.ended()}) before {name}")
            time.sleep(rng.uniform(0.0, 1.0))
            log(f"{name} at learner step ~{at:.0f}")
            t = time.monotonic()
            try:
                detail = _do(r, name)
            except ChaosError as exc:
                if train.alive():
                    raise
                raise ChaosError(
                    f"{exc}; the run ended meanwhile ({train.ended()}): a larger budget leaves "
                    "time to recover"
                ) from exc
            report.faults.append({"fault": name, "at_step": round(at), **detail})
            log(f"  {detail} ({time.monotonic() - t:.1f} s)")
        report.ended_by = train.wait(900)
        _final_checks(r)
    finally:
        train.close()
        if tmpfs is not None:
            subprocess.run(["umount", "-l", str(tmpfs)], capture_output=True)
        report.wall_s = time.monotonic() - t0
    return report


class _Train:
    """The run under test: the ``fusion train`` command, or its supervisor in a thread."""

    def __init__(self, run: str, config: Path, run_dir: Path, *, in_process: bool) -> None:
        self._out_path = run_dir.parent / f"{run}.out"
        self._proc: subprocess.Popen[bytes] | None = None
        self._thread: threading.Thread | None = None
        self._result: dict[str, Any] = {}
        self._stop = threading.Event()
        self._run_dir = run_dir
        if in_process:
            from fusionrl.app.supervisor import run_local
            from fusionrl.core.config import load_settings

            settings = load_settings(
                config,
                {"zenoh": {"run": run}, "cluster": {"runs_dir": str(run_dir.parent)}},
                preset="local",
            )

            self._out = open(self._out_path, "w")  # noqa: SIM115 - closed in close()

            def note(message: str) -> None:
                self._out.write(f"{time.strftime('%H:%M:%S')} {message}\n")
                self._out.flush()

            def target() -> None:
                try:
                    self._result["reason"] = run_local(
                        settings, run_dir=run_dir, stop=self._stop, log=note
                    ).reason
                except Exception as exc:  # noqa: BLE001 - reported by wait()
                    note(f"supervisor failed: {exc!r}")
                    self._result["error"] = exc

            self._thread = threading.Thread(target=target, name="chaos-supervisor", daemon=True)
            self._thread.start()
            return
        argv = fusion_argv(
            "train",
            "--run",
            run,
            "--config",
            str(config),
            "--runs-dir",
            str(run_dir.parent),
            "--no-eval",
        )
        env = {k: v for k, v in os.environ.items() if not k.startswith("FUSION_")}
        self._out = open(self._out_path, "w")  # noqa: SIM115 - closed in close()
        self._proc = subprocess.Popen(argv, env=env, stdout=self._out, stderr=subprocess.STDOUT)

    def alive(self) -> bool:
        if self._proc is not None:
            return self._proc.poll() is None
        return self._thread is not None and self._thread.is_alive()

    def ended(self) -> str:
        if self._proc is not None:
            return f"exit {self._proc.returncode}"
        return str(self._result.get("reason") or self._result.get("error"))

    def wait(self, timeout_s: float) -> str | None:
        """How the run ended (``budget``, ...); :class:`ChaosError` if it failed."""
        if self._proc is not None:
            rc = self._proc.wait(timeout=timeout_s)
            if rc != 0:
                raise ChaosError(f"fusion train exited {rc}; see {self._out_path}")
            summary = json.loads((self._run_dir / "summary.json").read_text())
            return summary.get("ended_by")
        if self._thread is None:
            return None
        self._thread.join(timeout_s)
        if "error" in self._result:
            raise ChaosError(f"the supervisor failed: {self._result['error']}")
        return self._result.get("reason")

    def close(self) -> None:
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.send_signal(signal.SIGTERM)
                try:
                    self._proc.wait(60)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
            self._out.close()
        elif self._thread is not None:
            self._stop.set()
            self._thread.join(60)
            self._out.close()


def _reached(stats: _Stats, train: _Train, step: float) -> Callable[[], bool]:
    def reached() -> bool:
        rec = stats.newest("learner") or {}
        return int(rec.get("learner/learner_steps", 0)) >= step or not train.alive()

    return reached


def _do(r: _Run, name: str) -> dict[str, Any]:
    if name in ("kill_replay", "corrupt_snapshot"):
        return _kill_replay(r, corrupt=name == "corrupt_snapshot")
    if name in ("kill_learner", "corrupt_checkpoint"):
        return _kill_learner(r, corrupt=name == "corrupt_checkpoint")
    if name == "kill_actor":
        return _kill_actor(r)
    if name == "restart_router":
        return _restart_router(r)
    return _full_disk(r)


def _final_checks(r: _Run) -> None:
    stats, report = r.stats, r.report
    stats.poll()
    if report.ended_by != "budget":
        raise ChaosError(f"the run ended by {report.ended_by!r}, not by its budget")
    learner = sorted(
        (x for x in stats.history if x.get("role") == "learner"), key=lambda x: x.get("time_s", 0)
    )
    versions = [int(x.get("learner/weights_version", 0)) for x in learner]
    falls = [(a, b) for a, b in zip(versions, versions[1:], strict=False) if b < a]
    if falls:
        raise ChaosError(f"the weights version fell: {falls[:3]}")
    report.learner_steps = max(int(x.get("learner/learner_steps", 0)) for x in learner)
    replay = stats.newest("replay") or {}
    rejects = {k: v for k, v in replay.get("replay/rejects", {}).items() if k != "duplicate"}
    if rejects:
        raise ChaosError(f"the replay refused more than resends: {rejects}")
    report.acked_transitions = stats.acked_transitions()
    report.final_pool = _final_pool(r.run_dir / "snapshots")
    if report.final_pool < report.acked_transitions:
        raise ChaosError(
            f"the final pool holds {report.final_pool} transitions, "
            f"{report.acked_transitions} were acknowledged"
        )


def _final_pool(snap_dir: Path) -> int:
    """Transitions in the newest complete snapshot plus the log after it (the replay's stop
    writes a final snapshot; the log covers anything after)."""
    from fusionrl.core.wire import KIND_EXPERIENCE, decode
    from fusionrl.replay.log import IngestLog

    snaps = _snapshots(snap_dir)
    tail = int(snaps[-1].name.split("-")[1]) if snaps else 0
    meta = json.loads((snaps[-1] / "meta.json").read_text()) if snaps else {}
    size = int(meta.get("tail", 0)) - int(meta.get("head", 0))
    log = IngestLog(snap_dir, fsync_period_s=1.0)
    extra = sum(len(decode(p, expect_kind=KIND_EXPERIENCE)[1]) for p in log.recover(tail))
    return size + extra


def main(
    faults: Annotated[
        int, typer.Option(help="Faults in all, of random kinds (each kind once first).")
    ] = 20,
    updates: Annotated[int, typer.Option(help="The run's learner budget.")] = 6_000,
    seed: Annotated[int, typer.Option(help="Seed of the fault plan.")] = 0,
    runs_dir: Annotated[str, typer.Option(help="Folder of the chaos run.")] = "runs",
    as_json: Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")] = False,
) -> None:
    """kill -9 of every role, a router restart, corrupt snapshots and checkpoints and a full
    disk at random moments of a real `fusion train`, with the invariants checked."""
    rng = random.Random(seed)
    plan = list(FAULTS) + [rng.choice(FAULTS[:-1]) for _ in range(max(0, faults - len(FAULTS)))]
    rng.shuffle(plan)
    try:
        report = run_chaos(
            runs_dir=Path(runs_dir),
            faults=plan,
            updates=updates,
            seed=seed,
            log=lambda m: typer.echo(m, err=True),
        )
    except ChaosError as exc:
        typer.echo(f"chaos: FAILED: {exc}", err=True)
        raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps(report.as_dict()))
    else:
        for k, v in report.as_dict().items():
            typer.echo(f"{k:24s} {v}")


if __name__ == "__main__":
    typer.run(main)
