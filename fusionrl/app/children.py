"""Child processes of a local run: start, signal, stop, restart backoff, scaling plan, config file.

The mechanics under :mod:`fusionrl.app.supervisor`, kept apart so each piece is unit-tested alone.

Each child runs in its own session and process group (``killpg`` reaches its helpers too) with
``PR_SET_PDEATHSIG``, so even a SIGKILLed supervisor leaves no orphans; stopping is SIGTERM
(the learner checkpoints, the replay snapshots), then SIGKILL after a timeout.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from fusionrl.core.command import fusion_argv
from fusionrl.core.config import Settings
from fusionrl.core.fileio import atomic_write_text
from fusionrl.core.spec import BEST_POLICY_FILE

__all__ = [
    "Backoff",
    "Child",
    "ClusterError",
    "RoleCommands",
    "child_env",
    "plan_scaling",
    "settings_to_toml",
    "stop_children",
    "write_settings",
]

# Run by the child before exec: PR_SET_PDEATHSIG (prctl option 1) asks the kernel to SIGTERM the
# child when the supervisor dies, even by SIGKILL; it survives execve. The parent-pid check
# closes the race where the supervisor died before prctl ran.
_LAUNCHER = (
    "import ctypes,os,signal,sys\n"
    "ctypes.CDLL(None).prctl(1, int(signal.SIGTERM))\n"
    "os.getppid() == int(sys.argv[1]) or sys.exit(70)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n"
)


class CpuLedger:
    """CPU seconds each supervised child has used over a whole run, by name, and the machine's.

    :meth:`observe` reads a child's process (``read``: pid -> CPU seconds, None when gone); a
    child restarted under the same name keeps its earlier processes' last readings, so a name's
    figure only grows (what a process used after its last reading, under one tick, is lost).
    :meth:`host` gives the machine's busy and elapsed CPU seconds over the same time, which
    tells the run's part from what other processes took (``fusionrl.app.summary.cpu_shares``).
    """

    def __init__(
        self,
        read: Callable[[int], float | None],
        host: Callable[[], tuple[float, float] | None] = lambda: None,
    ) -> None:
        self._read = read
        self._host = host
        self._host0 = host()
        self._host_last = self._host0
        self._last: dict[str, tuple[int, float]] = {}
        self._done: dict[str, float] = {}

    def observe(self, name: str, pid: int | None) -> None:
        used = None if pid is None else self._read(pid)
        if pid is None or used is None:
            return
        last = self._last.get(name)
        if last is not None and last[0] != pid:  # restarted: the old process's part is done
            self._done[name] = self._done.get(name, 0.0) + last[1]
        self._last[name] = (pid, used)

    def observe_host(self) -> None:
        self._host_last = self._host() or self._host_last

    def totals(self) -> dict[str, float]:
        """CPU seconds by child name so far."""
        return {
            name: round(self._done.get(name, 0.0) + used, 2)
            for name, (_, used) in sorted(self._last.items())
        }

    def host(self) -> dict[str, float] | None:
        """The machine's busy and elapsed CPU seconds (all cores) since the ledger started."""
        if self._host0 is None or self._host_last is None:
            return None
        busy, total = (b - a for a, b in zip(self._host0, self._host_last, strict=True))
        return {"busy_s": round(busy, 2), "capacity_s": round(total, 2)}


class ClusterError(RuntimeError):
    """The local run cannot go on (router never came up, a critical role keeps crashing)."""


# --------------------------------------------------------------------------- pure helpers


@dataclass
class Backoff:
    """Exponential restart delay: base, 2 base, 4 base ... capped; a long healthy run resets it."""

    base_s: float
    max_s: float
    healthy_after_s: float
    crashes_in_row: int = 0

    def next_delay_s(self, ran_s: float) -> float:
        if ran_s >= self.healthy_after_s:
            self.crashes_in_row = 0
        delay = min(self.max_s, self.base_s * (2.0**self.crashes_in_row))
        self.crashes_in_row += 1
        return delay


def plan_scaling(running: Iterable[int], target: int) -> tuple[list[int], list[int]]:
    """Which actor indices to start and which to stop to reach ``target`` actors.

    New actors take the lowest free indices (so ids stay small and Ape-X epsilons stay spread);
    surplus actors are the highest indices.
    """
    if target < 0:
        raise ValueError(f"target number of actors must be >= 0, got {target}")
    have = sorted(set(running))
    if len(have) > target:
        return [], have[target:][::-1]
    start: list[int] = []
    i = 0
    taken = set(have)
    while len(have) + len(start) < target:
        if i not in taken:
            start.append(i)
        i += 1
    return start, []


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table; None entries are left out like top-level ones
        items = (f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items() if x is not None)
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"cannot write {type(v).__name__} value {v!r} as TOML")


def settings_to_toml(settings: Settings) -> str:
    """The settings as TOML, one ``[section]`` per role; ``None`` fields are left out."""
    lines = ["# Written by the fusion supervisor: the resolved settings every child reads."]
    for section, values in settings.model_dump(mode="json").items():
        lines.append(f"\n[{section}]")
        for name, value in values.items():
            if value is not None:
                lines.append(f"{name} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def write_settings(settings: Settings, path: Path) -> None:
    """Write ``config.toml`` and check it reads back as the very same settings."""
    text = settings_to_toml(settings)
    if Settings(**tomllib.loads(text)) != settings:
        raise ClusterError(
            "the resolved settings do not survive TOML (a field set to None whose default is not?)"
        )
    atomic_write_text(path, text)


# --------------------------------------------------------------------------- children


@dataclass
class RoleCommands:
    """The argv of each role's child. The default runs ``python -m fusionrl ROLE``; tests swap
    in small fake commands."""

    config_path: Path
    run: str
    run_dir: Path
    python: str = sys.executable

    def _fusion(self, *args: str) -> list[str]:
        return fusion_argv(*args, python=self.python)

    def router(self, endpoint: str) -> list[str]:
        return self._fusion("router", "--run", self.run, "--listen", endpoint)

    def replay(self, endpoint: str) -> list[str]:
        return self._fusion(
            "replay",
            "--run",
            self.run,
            "--connect",
            endpoint,
            "--config",
            str(self.config_path),
            "--snapshot-dir",
            str(self.run_dir / "snapshots"),
        )

    def learner(self, endpoint: str) -> list[str]:
        return self._fusion(
            "learner",
            "--run",
            self.run,
            "--connect",
            endpoint,
            "--config",
            str(self.config_path),
            "--checkpoint-dir",
            str(self.run_dir / "checkpoints"),
            "--tensorboard-dir",
            str(self.run_dir / "tensorboard"),
        )

    def evaluator(self, endpoint: str) -> list[str]:
        return self._fusion(
            "evaluator",
            "--run",
            self.run,
            "--connect",
            endpoint,
            "--config",
            str(self.config_path),
            "--tensorboard-dir",
            str(self.run_dir / "tensorboard" / "eval"),
            "--best",
            str(self.run_dir / "checkpoints" / BEST_POLICY_FILE),
        )

    def actor(self, endpoint: str, index: int) -> list[str]:
        return self._fusion(
            "actor",
            "--run",
            self.run,
            "--connect",
            endpoint,
            "--config",
            str(self.config_path),
            "--index",
            str(index),
            "--id",
            f"actor-{index}",
        )


def child_env(*, threads: int | None = 1) -> dict[str, str]:
    """The supervisor's environment without ``FUSION_*`` (already resolved into config.toml)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FUSION_")}
    repo = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


@dataclass
class Child:
    """One supervised process: its own process group, its log file, its restart state."""

    name: str
    role: str
    argv: list[str]
    log_path: Path
    backoff: Backoff
    env: dict[str, str] = field(default_factory=child_env)
    index: int | None = None
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    restart_at: float | None = None
    retiring: bool = False
    last_rc: int | None = None
    _log: IO[bytes] | None = None

    def start(self) -> None:
        """Start (or restart) the process in a new session, its output appended to its log."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.close_log()
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - kept open while the child runs
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
        self._log.write(f"\n=== {stamp} start #{self.restarts}: {' '.join(self.argv)}\n".encode())
        self._log.flush()
        launcher = [sys.executable, "-I", "-S", "-c", _LAUNCHER, str(os.getpid())]
        self.proc = subprocess.Popen(
            launcher + self.argv,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=self.env,
            start_new_session=True,  # own process group: killpg reaches its helpers too
            close_fds=True,
        )
        self.started_at = time.monotonic()
        self.restart_at = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def poll(self) -> int | None:
        """The exit status once the process ended (it is reaped), else None."""
        if self.proc is None:
            return None
        return self.proc.poll()

    def signal_group(self, sig: int) -> None:
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)

    def log_tail(self, lines: int = 15) -> str:
        """The last lines of the child's log, for an error message."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(0, os.SEEK_END)
                f.seek(max(0, f.tell() - 8192))
                text = f.read().decode(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


def stop_children(
    children: Iterable[Child], *, timeout_s: float, hurry: Callable[[], bool] = lambda: False
) -> dict[str, int | None]:
    """SIGTERM every child's group, wait up to ``timeout_s`` (less once ``hurry()`` turns true,
    e.g. a second Ctrl-C), then SIGKILL what is left.

    Returns each child's exit status. The group is signalled again after the leader exited, so
    a helper process the child left behind is not orphaned.
    """
    group = [c for c in children if c.proc is not None]
    for c in group:
        if c.running():
            c.signal_group(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while any(c.running() for c in group) and time.monotonic() < deadline and not hurry():
        time.sleep(0.05)
    for c in group:
        proc = c.proc
        if proc is None:
            continue
        if proc.poll() is None:
            c.signal_group(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(10)
    for c in group:
        c.signal_group(signal.SIGKILL)  # stragglers of the group, if any
        c.last_rc = c.proc.returncode if c.proc is not None else None
        c.close_log()
    return {c.name: c.last_rc for c in group}
