"""The robot side installed as a robot would have it: a clean virtual environment with the
package (``--no-deps``) and only the ``robot`` extra's packages from pyproject.toml, no torch,
pybullet or matplotlib. In it, the sensor node of the robot lidar and the ONNX policy node run
against a real router for a few ticks: frames in, scans out, actions out.

Building the environment takes about 15 s here (pip from this machine's configured indexes).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
import tomllib
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO, child_env, stop_process, wait_for

from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.robot.scan import Scan, decode_action, decode_scan, encode_scan

pytestmark = pytest.mark.integration

# What the package is built from (the rest of the checkout stays out of the copy).
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "fusionrl")
HEAVY = ("torch", "pybullet", "matplotlib", "tensorboard", "safetensors")


def robot_extra() -> list[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    return list(project["optional-dependencies"]["robot"])


def pip(venv: Path, *args: str) -> None:
    out = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.fixture(scope="module")
def robot_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("robot-extra")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(path, src / name)
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    pip(venv, *robot_extra())
    pip(venv, "--no-deps", str(src))
    return venv


def venv_env() -> dict[str, str]:
    """The children's environment without this checkout on PYTHONPATH: the venv's own copy."""
    env = child_env()
    env.pop("PYTHONPATH", None)
    return env


def test_the_robot_extra_leaves_out_the_training_stack(robot_venv: Path) -> None:
    probe = f"import importlib.util as u; print([m for m in {HEAVY!r} if u.find_spec(m)])"
    out = subprocess.run(
        [str(robot_venv / "bin" / "python"), "-c", probe],
        capture_output=True,
        text=True,
        env=venv_env(),
        cwd=robot_venv,
        check=True,
    )
    assert out.stdout.strip() == "[]"


class _Watch:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.scans: list[Scan] = []
        self.actions: list[Any] = []

    def on_scan(self, sample: Any) -> None:
        with self.lock:
            self.scans.append(decode_scan(sample.payload.to_bytes()))

    def on_action(self, sample: Any) -> None:
        with self.lock:
            self.actions.append(decode_action(sample.payload.to_bytes()))


def test_the_onnx_policy_and_sensor_nodes_run_with_the_robot_extra_only(
    robot_venv: Path, router_endpoint: str, tmp_path: Path
) -> None:
    from fusionrl.models import make_q_network
    from fusionrl.models.export import export_onnx

    onnx = tmp_path / "acc-dp.onnx"
    export_onnx(make_q_network("acc-dp", seed=3), onnx, present_dtype="bool")
    run = f"rx-{uuid.uuid4().hex[:6]}"
    common = ["--run", run, "--connect", router_endpoint, "--realtime"]
    fusion = str(robot_venv / "bin" / "fusion")
    keys = Keys(run)
    settings = load_settings(None, {"zenoh": {"run": run, "connect": (router_endpoint,)}})
    watch = _Watch()
    procs: list[subprocess.Popen[bytes]] = []
    logs = tmp_path / "logs"
    logs.mkdir()

    def start(name: str, *args: str) -> None:
        with (logs / f"{name}.log").open("wb") as log:
            procs.append(
                subprocess.Popen(
                    [fusion, "robot", *args, *common],
                    env=venv_env(),
                    cwd=tmp_path,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )

    def log_text() -> str:
        return "\n".join(f"{p.name}:\n{p.read_text()}" for p in sorted(logs.iterdir()))

    with open_session(settings.zenoh) as session:
        subs = [
            session.declare_subscriber(keys.robot_scan("robot"), watch.on_scan),
            session.declare_subscriber(keys.robot_action, watch.on_action),
        ]
        try:
            start("policy", "policy", "--weights", str(onnx))
            start("sensor", "sensor", "--sensor", "robot")
            ranges = np.linspace(0.5, 2.0, 128, dtype=np.float32)

            def fused_actions() -> bool:
                assert all(p.poll() is None for p in procs), log_text()
                session.put(
                    keys.robot_frame("robot"),
                    encode_scan(Scan(0, len(watch.scans), 7, time.time(), ranges)),
                )
                with watch.lock:
                    return sum(a.present == (True, False, False) for a in watch.actions) >= 3

            wait_for(fused_actions, 60, "three actions decided on the robot lidar's scans")
            with watch.lock:
                assert watch.scans and np.array_equal(watch.scans[-1].ranges, ranges)
                assert all(0 <= a.action < 7 for a in watch.actions)
        finally:
            for sub in subs:
                sub.undeclare()
            for proc in procs:
                stop_process(proc)
