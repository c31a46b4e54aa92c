"""The wheel as a user gets it: built from a copy of the sources, installed (not editable) into
a fresh virtual environment, and run from a folder outside the clone.

- The wheel and the installed environment hold exactly one top-level package of ours,
  ``fusionrl``, beside its ``fusionrl-*.dist-info``; the dist-info's RECORD names nothing else
  but the ``bin/fusion`` script.
- With that venv's ``fusion``: ``fusion train --updates 300`` writes its weights, ``fusion eval``
  scores them, ``fusion robot --episodes 1`` runs the robot side on them (lock-step: the same
  return as ``fusion eval``'s first start), and ``gym.make("fusion/SearchPick-v0")`` steps the
  arena.

To keep it fast, torch and the other third-party packages are not installed again: a ``.pth``
file in the new venv's site-packages appends the dev venv's site-packages to ``sys.path``. A
path line in a ``.pth`` does not run the ``.pth`` files of the folder it adds, so the dev venv's
editable finder (``__editable__*.pth``) stays out; the test checks that ``fusionrl`` cannot be
imported there before the install and comes from the new venv after it.

About 1-2 minutes here (the build 2 s, the venv 5 s, training 20-60 s on 2 busy cores).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO
from test_robot_extra import SOURCES

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

DIST_INFO = "fusionrl-0.1.0.dist-info"
OURS = {"fusionrl", DIST_INFO}
# What a build leaves beside the sources; none of it may appear in the checkout.
BUILD_LITTER = ("build", "dist", "*.egg-info", "fusionrl/*.egg-info")

# One actor, a small replay, no learning-curve evaluator: the run is too short for its period.
CONFIG = """
[replay]
capacity = 4000
min_size_to_sample = 256

[actor]
num_envs = 4

[cluster]
actors = 1
evaluator = false
"""


@dataclass(frozen=True)
class Venv:
    root: Path
    site: Path
    before: frozenset[str]  # site-packages before the install
    after: frozenset[str]  # and after it
    bin_before: frozenset[str]
    bin_after: frozenset[str]

    @property
    def python(self) -> str:
        return str(self.root / "bin" / "python")

    @property
    def fusion(self) -> str:
        return str(self.root / "bin" / "fusion")

    def run(self, *argv: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        """``argv`` (its first item the program) in this venv from ``cwd``; it must exit 0."""
        assert not cwd.resolve().is_relative_to(REPO), cwd
        done = subprocess.run(
            list(argv),
            cwd=cwd,
            env=venv_env(self.root),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        assert done.returncode == 0, (argv, done.stdout[-4000:], done.stderr[-4000:])
        return done


def venv_env(root: Path) -> dict[str, str]:
    """The venv at ``root`` activated: no ``FUSION_*`` settings, nothing on PYTHONPATH."""
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("FUSION_", "FUSIONRL_")) and k not in ("PYTHONPATH", "PYTHONHOME")
    }
    env["PATH"] = str(root / "bin") + os.pathsep + env.get("PATH", "")
    env["VIRTUAL_ENV"] = str(root)
    env["OMP_NUM_THREADS"] = "1"
    return env


def litter() -> set[str]:
    return {str(p.relative_to(REPO)) for pattern in BUILD_LITTER for p in REPO.glob(pattern)}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel, built without build isolation (the dev venv's setuptools) from a copy of the
    sources; the checkout is left as it was."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(path, src / name)
    before = litter()
    dist = root / "dist"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-cache-dir",
            "--quiet",
            "--wheel-dir",
            str(dist),
            str(src),
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert litter() == before, "the build wrote into the checkout"
    wheels = list(dist.glob("fusionrl-*.whl"))
    assert [w.name for w in wheels] == ["fusionrl-0.1.0-py3-none-any.whl"]
    return wheels[0]


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Venv:
    """A fresh venv that sees the dev venv's third-party packages (not its editable fusionrl),
    with the wheel installed in it."""
    root = tmp_path_factory.mktemp("venv") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(root)], check=True, timeout=300)
    py = str(root / "bin" / "python")
    purelib = "import sysconfig; print(sysconfig.get_path('purelib'))"
    out = subprocess.run([py, "-c", purelib], capture_output=True, text=True, check=True)
    site = Path(out.stdout.strip())
    dev_site = {sysconfig.get_path("purelib"), sysconfig.get_path("platlib")}
    (site / "_fusionrl_dev_site.pth").write_text("".join(f"{d}\n" for d in sorted(dev_site)))
    scratch = tmp_path_factory.mktemp("outside")
    env = venv_env(root)

    # Before the install: the dev venv's torch is there, its editable fusionrl is not.
    probe = (
        "import importlib.util as u, json, sys, torch\n"
        "print(json.dumps({'torch': torch.__file__,"
        " 'fusionrl': u.find_spec('fusionrl') is not None,"
        " 'editable': [m for m in sys.modules if 'editable' in m]}))"
    )
    seen = json.loads(
        subprocess.run(
            [py, "-c", probe], cwd=scratch, env=env, capture_output=True, text=True, check=True
        ).stdout
    )
    assert any(Path(seen["torch"]).is_relative_to(d) for d in dev_site), seen
    assert seen["fusionrl"] is False and seen["editable"] == [], (
        "the dev venv's fusionrl leaks into the new venv",
        seen,
    )

    before = frozenset(p.name for p in site.iterdir())
    bin_before = frozenset(p.name for p in (root / "bin").iterdir())
    done = subprocess.run(
        [py, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", str(wheel)],
        cwd=scratch,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return Venv(
        root,
        site,
        before,
        frozenset(p.name for p in site.iterdir()),
        bin_before,
        frozenset(p.name for p in (root / "bin").iterdir()),
    )


@pytest.fixture(scope="module")
def outside(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The working folder of every command: outside the clone."""
    cwd = tmp_path_factory.mktemp("work")
    assert not cwd.resolve().is_relative_to(REPO)
    return cwd


def test_the_wheel_holds_one_top_level_package(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as whl:
        names = whl.namelist()
        entry_points = whl.read(f"{DIST_INFO}/entry_points.txt").decode()
    assert {n.split("/")[0] for n in names} == OURS
    # the package data the commands need: the shipped starts, the marker of a typed package
    assert "fusionrl/py.typed" in names
    assert any(n.startswith("fusionrl/evaluation/") and n.endswith(".json") for n in names)
    assert "fusion = fusionrl.app.cli:main" in entry_points
    if f"{DIST_INFO}/top_level.txt" in names:
        with zipfile.ZipFile(wheel) as whl:
            assert whl.read(f"{DIST_INFO}/top_level.txt").decode().split() == ["fusionrl"]


def test_the_install_adds_fusionrl_its_dist_info_and_the_fusion_script_only(venv: Venv) -> None:
    assert venv.after - venv.before == OURS and venv.before <= venv.after
    assert venv.bin_after - venv.bin_before == {"fusion"}
    with (venv.site / DIST_INFO / "RECORD").open(newline="") as f:
        recorded = {(venv.site / row[0]).resolve() for row in csv.reader(f) if row}
    package, dist_info = venv.site / "fusionrl", venv.site / DIST_INFO
    script = (venv.root / "bin" / "fusion").resolve()
    strays = [
        p
        for p in recorded
        if p != script and not p.is_relative_to(package) and not p.is_relative_to(dist_info)
    ]
    assert strays == [], strays
    assert script in recorded
    # every file of the package is recorded (nothing has run from it yet)
    on_disk = {p.resolve() for p in package.rglob("*") if p.is_file()}
    assert on_disk and on_disk == {p for p in recorded if p.is_relative_to(package)}
    assert (package / "__init__.py").resolve() in recorded


def test_fusionrl_is_imported_from_the_new_venv_not_the_clone(venv: Venv, outside: Path) -> None:
    probe = (
        "import json, sys, fusionrl, fusionrl.app.cli\n"
        "print(json.dumps({'file': fusionrl.__file__, 'cli': fusionrl.app.cli.__file__,"
        " 'editable': [m for m in sys.modules if 'editable' in m],"
        " 'finders': [type(f).__name__ for f in sys.meta_path]}))"
    )
    seen = json.loads(venv.run(venv.python, "-c", probe, cwd=outside).stdout)
    for key in ("file", "cli"):
        assert Path(seen[key]).is_relative_to(venv.site / "fusionrl"), seen
    assert seen["editable"] == [] and not any("Editable" in f for f in seen["finders"]), seen
    assert venv.run(venv.fusion, "--version", cwd=outside).stdout.split() == ["fusionrl", "0.1.0"]
    main = venv.run(venv.python, "-m", "fusionrl", "--version", cwd=outside)
    assert main.stdout.split() == ["fusionrl", "0.1.0"]


@pytest.fixture(scope="module")
def trained(venv: Venv, outside: Path) -> Path:
    """``fusion train --updates 300`` of the installed package; its run folder."""
    config = outside / "tiny.toml"
    config.write_text(CONFIG)
    run, runs = f"wheel-{uuid.uuid4().hex[:6]}", outside / "runs"
    venv.run(
        venv.fusion,
        "train",
        "--updates",
        "300",
        "--run",
        run,
        "--runs-dir",
        str(runs),
        "--config",
        str(config),
        "--router-port",
        "0",
        "--device",
        "cpu",
        "--no-eval",
        "--seed",
        "0",
        "--wall-limit-s",
        "540",
        cwd=outside,
        timeout=600,
    )
    return runs / run


def weights(run_dir: Path) -> Path:
    return run_dir / "checkpoints" / "policy.safetensors"


def test_fusion_train_writes_the_weights(trained: Path, venv: Venv) -> None:
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["ended_by"] == "budget" and summary["learner_steps"] >= 300, summary
    assert weights(trained).is_file() and weights(trained).stat().st_size > 10_000
    assert Path(summary["final_policy"]) == weights(trained)
    assert summary["env_steps"] > 0 and summary["updates_per_s"] > 0
    # the installed package: its version, and no git checkout to take a commit from
    assert summary["versions"]["fusionrl"] == "0.1.0"
    assert summary["git"] == {"commit": None, "dirty": None}
    # every role ran on the new venv's interpreter
    for role in ("router", "replay", "learner", "actor-0"):
        log = (trained / "logs" / f"{role}.log").read_text()
        assert f"start #0: {venv.python} -m fusionrl " in log, (role, log[-2000:])


@pytest.fixture(scope="module")
def evaluated(trained: Path, venv: Venv, outside: Path) -> dict[str, Any]:
    out = outside / "eval.json"
    done = venv.run(
        venv.fusion,
        "eval",
        "--weights",
        str(weights(trained)),
        "--episodes",
        "3",
        "--device",
        "cpu",
        "--out",
        str(out),
        "--json",
        cwd=outside,
        timeout=300,
    )
    record = json.loads(done.stdout.strip().splitlines()[-1])
    assert json.loads(out.read_text()) == record
    return record


def test_fusion_eval_scores_the_trained_weights(evaluated: dict[str, Any]) -> None:
    assert evaluated["episodes"] == 3 and evaluated["learner_step"] >= 300
    assert len(evaluated["returns"]) == 3 and len(evaluated["lengths"]) == 3
    assert all(isinstance(r, float) and math.isfinite(r) for r in evaluated["returns"])
    assert all(1 <= n <= evaluated["max_episode_steps"] for n in evaluated["lengths"])
    summary, quality = evaluated["summary"], evaluated["quality"]
    assert math.isfinite(summary["median_return"]) and 0.0 <= summary["success_rate"] <= 1.0
    # the references ran too: the score is normalised between random (0) and scripted (1)
    assert math.isfinite(quality["normalised_score"])


def test_fusion_robot_runs_an_episode_like_fusion_eval(
    trained: Path, evaluated: dict[str, Any], venv: Venv, outside: Path
) -> None:
    out, logs = outside / "robot.json", outside / "robot-logs"
    venv.run(
        venv.fusion,
        "robot",
        "--weights",
        str(weights(trained)),
        "--episodes",
        "1",
        "--lockstep",
        "--run",
        f"wr-{uuid.uuid4().hex[:6]}",
        "--out",
        str(out),
        "--log-dir",
        str(logs),
        "--timeout-s",
        "240",
        cwd=outside,
        timeout=300,
    )
    record = json.loads(out.read_text())
    assert record["episodes"] == 1 and record["robot"]["mode"] == "lockstep", record
    assert record["robot"]["stalled_episodes"] == 0
    assert {p.name for p in logs.glob("*.log")} >= {"plant.log", "policy.log", "router.log"}
    # lock-step, no link faults: the robot side takes fusion eval's actions on the same start
    assert record["lengths"] == evaluated["lengths"][:1]
    assert record["returns"] == pytest.approx(evaluated["returns"][:1], rel=0, abs=1e-9)


@pytest.mark.parametrize("env_id", ["fusion/SearchPick-v0", "fusionrl.arena:fusion/SearchPick-v0"])
def test_gymnasium_makes_and_steps_the_arena(venv: Venv, outside: Path, env_id: str) -> None:
    # the plain id after importing fusionrl.arena; the module:id form from a bare interpreter
    imports = "import fusionrl.arena" if ":" not in env_id else "pass"
    probe = (
        "import json, math, sys\n"
        "import gymnasium as gym\n"
        f"{imports}\n"
        f"env = gym.make({env_id!r})\n"
        "obs, info = env.reset(seed=0)\n"
        "assert env.observation_space.contains(obs), obs\n"
        "obs, reward, terminated, truncated, info = env.step(env.action_space.sample())\n"
        "arena = sys.modules[type(env.unwrapped).__module__]\n"
        "print(json.dumps({'id': env.spec.id, 'actions': int(env.action_space.n),"
        " 'reward': float(reward), 'contains': bool(env.observation_space.contains(obs)),"
        " 'arena': arena.__file__, 'elapsed': info['elapsed_steps']}))\n"
        "env.close()\n"
    )
    seen = json.loads(venv.run(venv.python, "-c", probe, cwd=outside, timeout=120).stdout)
    assert seen["id"] == "fusion/SearchPick-v0" and seen["actions"] == 7, seen
    assert seen["contains"] and math.isfinite(seen["reward"]) and seen["elapsed"] == 1, seen
    assert Path(seen["arena"]).is_relative_to(venv.site / "fusionrl" / "arena"), seen
