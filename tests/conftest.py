"""Shared fixtures: free ports, a real `fusion router` process on loopback, random transitions."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fusionrl.core.command import fusion_argv
from fusionrl.core.lifecycle import stop_process
from fusionrl.core.net import free_port, wait_port
from fusionrl.core.wire import Transitions

REPO = Path(__file__).resolve().parents[1]


def random_transitions(n: int, seed: int) -> Transitions:
    """``n`` plausible transitions (ranges 0.1-5 m, every sensor present, 10% terminated)."""
    rng = np.random.default_rng(seed)
    t = Transitions.empty(n)
    t.scans_mm[:] = rng.integers(100, 5000, t.scans_mm.shape)
    t.next_scans_mm[:] = rng.integers(100, 5000, t.next_scans_mm.shape)
    t.present[:] = True
    t.next_present[:] = True
    t.action[:] = rng.integers(0, 7, n)
    t.reward[:] = -rng.random(n)
    t.terminated[:] = rng.random(n) < 0.1
    t.episode_id[:] = seed * 1_000_000 + np.arange(n)
    return t


def wait_for(pred: Callable[[], Any], timeout_s: float, what: str, every_s: float = 0.1) -> Any:
    """Poll ``pred`` every ``every_s`` until it returns something truthy (returned), or fail."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if got := pred():
            return got
        time.sleep(every_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@contextmanager
def replay_process(endpoint: str, *extra: str, run: str) -> Iterator[subprocess.Popen[bytes]]:
    """A real `fusion replay` of ``run`` on the router at ``endpoint`` with the options ``extra``;
    stopped (SIGTERM, then SIGKILL) on leaving, whatever happened."""
    proc = subprocess.Popen(
        fusion_argv("replay", "--run", run, "--connect", endpoint, *extra),
        env=child_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        yield proc
    finally:
        stop_process(proc, 20.0)


@contextmanager
def secured_router(passwords: dict[str, str], *extra: str) -> Iterator[str]:
    """A real `fusion deploy router` on a free loopback port (plain TCP) with these users'
    passwords in its environment and the options ``extra`` (``--actors N``, ``--robot``); its
    endpoint, and the router stopped on leaving."""
    from fusionrl.app.security import password_env

    env = {k: v for k, v in child_env().items() if not k.startswith("FUSIONRL_")}
    env.update({password_env(user): pw for user, pw in passwords.items()})
    port = free_port()
    proc = subprocess.Popen(
        fusion_argv("deploy", "router", "--listen", f"tcp/127.0.0.1:{port}", *extra),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        wait_port(port)
        yield f"tcp/127.0.0.1:{port}"
    finally:
        stop_process(proc)


def start_logged(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """``fusion ARGS`` as a child process, its stdout and stderr appended to ``log``."""
    with log.open("ab") as out:
        return subprocess.Popen(
            fusion_argv(*args), env=child_env(), stdout=out, stderr=subprocess.STDOUT
        )


def child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FUSION_")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """A `fusion router` subprocess on a free loopback port; yields its endpoint."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        fusion_argv("router", "--listen", endpoint),
        env=child_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        wait_port(port)
        yield endpoint
    finally:
        stop_process(proc)


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    """One intra-op thread where a test uses torch: on a shared 2-core machine OpenMP's
    spinning threads stall. Tests that never imported torch are left alone."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
