"""``fusion robot``: the whole robot side on one machine, each part its own process.

It starts a ``fusion router`` on a free loopback port (unless ``--connect`` names one), the three
sensor nodes, the policy node and the plant, with the same options each would take on its own
host; waits for the plant to finish its episodes; then stops everything (SIGTERM, then SIGKILL
after 10 s) and returns the plant's exit status. Each child's output goes to
``<log_dir>/<name>.log``.

Against a secured router (``fusion deploy router --robot``, fusionrl/app/security/grants.py) each
part must log in as its own user: with ``users=True`` (``fusion robot --users``) every child gets
``FUSION_ZENOH__USER`` set to its name (``sensor-<s>``, ``policy``, ``plant``) and
``FUSION_ZENOH__PASSWORD`` from ``FUSIONRL_<USER>_PASSWORD`` (the variables ``fusion deploy
secrets --robot`` writes); TLS settings come from ``--config`` or ``FUSION_ZENOH__*`` as for
any process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from fusionrl.core.command import fusion_argv
from fusionrl.core.lifecycle import stop_process
from fusionrl.core.net import free_port, wait_port
from fusionrl.core.spec import SENSORS

__all__ = ["PART_USERS", "login_env", "run_robot"]

# The launcher's children, by name: also their zenoh users on a secured router
# (fusionrl/app/security/grants.py, ROBOT_USERS, holds the same names;
# tests/unit/test_security_identity.py checks they agree).
PART_USERS = ("policy", "plant", *(f"sensor-{s}" for s in SENSORS))


def login_env(user: str, environ: Mapping[str, str]) -> dict[str, str]:
    """``environ`` with the zenoh login of ``user``: ``FUSION_ZENOH__USER`` and
    ``FUSION_ZENOH__PASSWORD`` from ``FUSIONRL_<USER>_PASSWORD``; ValueError names a missing one.
    """
    var = f"FUSIONRL_{user.upper().replace('-', '_')}_PASSWORD"
    password = environ.get(var)
    if not password:
        raise ValueError(f"--users: set {var} (fusion deploy secrets --robot writes it)")
    return {**environ, "FUSION_ZENOH__USER": user, "FUSION_ZENOH__PASSWORD": password}


def run_robot(
    *,
    common: list[str],
    weights: str,
    plant_args: list[str],
    connect: list[str] | None,
    log_dir: Path,
    timeout_s: float | None = None,
    users: bool = False,
) -> int:
    """Start router (if needed), nodes, policy and plant; wait for the plant; stop all.

    ``common`` are the options every robot process takes (run, timing, links, --config);
    ``plant_args`` the plant's own (episodes, starts, --out). ``users``: each part logs in as
    its own user (:func:`login_env`); needs ``connect`` (the launcher's own router has none).
    """
    if users and not connect:
        raise ValueError("--users needs --connect: the launcher's own router has no users")
    envs = {u: login_env(u, os.environ) for u in PART_USERS} if users else {}
    log_dir.mkdir(parents=True, exist_ok=True)
    procs: list[tuple[str, subprocess.Popen[bytes]]] = []
    files = []

    def start(name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        log = open(log_dir / f"{name}.log", "wb")  # noqa: SIM115 (closed in the finally)
        files.append(log)
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=envs.get(name))
        procs.append((name, proc))
        return proc

    try:
        if connect:
            endpoints = [a for ep in connect for a in ("--connect", ep)]
        else:
            port = free_port()
            endpoint = f"tcp/127.0.0.1:{port}"
            start("router", fusion_argv("router", "--listen", endpoint))
            try:
                wait_port(port, 20.0)
            except TimeoutError as exc:
                raise RuntimeError(f"the router did not listen on {endpoint} within 20 s") from exc
            endpoints = ["--connect", endpoint]
        for sensor in SENSORS:
            start(
                f"sensor-{sensor}",
                fusion_argv("robot", "sensor", "--sensor", sensor, *endpoints, *common),
            )
        start("policy", fusion_argv("robot", "policy", "--weights", weights, *endpoints, *common))
        plant = start("plant", fusion_argv("robot", "plant", *endpoints, *common, *plant_args))
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while plant.poll() is None:
            for name, proc in procs:
                if proc is not plant and proc.poll() is not None and name != "router":
                    # a node that died is the plant's problem to notice (absent sensor); the
                    # launcher only reports it
                    print(f"fusion robot: {name} exited with {proc.returncode}", file=sys.stderr)
                    procs.remove((name, proc))
                    break
            if deadline is not None and time.monotonic() > deadline:
                print(f"fusion robot: timed out after {timeout_s} s", file=sys.stderr)
                return 124
            time.sleep(0.2)
        return int(plant.returncode)
    finally:
        for _, proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for _, proc in reversed(procs):
            stop_process(proc)
        for f in files:
            f.close()
