"""`fusion refine` end to end (Eq. 3, Sec. V-C): a tiny budget of the real command.

The command starts its own router (on a free loopback port given with --listen), a replay, a
learner in mode refine and one actor acting greedily with the teacher's weights file, all as
real processes; nothing is replaced. With ``--data student`` the actor acts instead with the
student's own newest weights, the corner sensors hidden from it per episode. Afterwards the
refined acc-dp weights must answer with the robot's lidar alone much closer to what the teacher
answers with every sensor than the teacher itself (the student's starting point) does: DropPath
taught the student the missing sensors.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch
from conftest import child_env, free_port, fusion_argv

from fusionrl.arena import VectorArena
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights

pytestmark = pytest.mark.integration

UPDATES = 150
TEACHER_VERSION = 7

# No learning-curve evaluator: the run is too short for one of its periods.
CONFIG = """
[cluster]
evaluator = false
"""


def _gap(net: torch.nn.Module, teacher: torch.nn.Module, scans: torch.Tensor) -> float:
    """Mean squared gap between ``net`` on the robot's lidar alone and ``teacher`` on all three."""
    every = torch.ones(scans.shape[0], 3, dtype=torch.bool)
    robot_only = every.clone()
    robot_only[:, 1:] = False
    with torch.no_grad():
        return float((net(scans, robot_only) - teacher(scans, every)).pow(2).mean())


def _distance(a: torch.nn.Module, b: torch.nn.Module) -> float:
    """Euclidean distance between two networks' parameters (same names and shapes)."""
    sb = b.state_dict()
    return float(sum((v - sb[k]).pow(2).sum() for k, v in a.state_dict().items()) ** 0.5)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("data", ["teacher", "student"])
def test_fusion_refine_moves_the_student_towards_the_teacher(tmp_path: Path, data: str) -> None:
    teacher_path = tmp_path / "late-acc.safetensors"
    # seed 11: not the learner's own initialisation (seed 0), which a student that failed to
    # start from the teacher would have
    teacher = make_q_network("late-acc", seed=11).eval()
    model_weights.save(
        teacher_path, teacher, architecture="late-acc", version=TEACHER_VERSION, learner_step=1000
    )
    config = tmp_path / "refine.toml"
    config.write_text(CONFIG)
    out = tmp_path / "acc-dp.safetensors"
    runs = tmp_path / "runs"
    options = {
        "--teacher": teacher_path,
        "--out": out,
        "--updates": UPDATES,
        "--samples": 4000,
        "--min-size": 256,
        "--actors": 1,
        "--envs": 8,
        "--runs-dir": runs,
        "--run": "itest-refine",
        "--listen": f"tcp/127.0.0.1:{free_port()}",
        "--config": config,
        "--data": data,
    }
    args = [part for name, value in options.items() for part in (name, str(value))]
    done = subprocess.run(
        fusion_argv("refine", *args, "--no-eval", "--json"),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=200,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["mode"] == "refine" and summary["ended_by"] == "budget"
    assert summary["teacher"] == str(teacher_path.resolve())
    assert summary["refined_weights"] == str(out) and summary["learner_steps"] >= UPDATES

    refined = model_weights.load(out, expect_architecture="acc-dp")
    assert refined.learner_step >= UPDATES
    student = model_weights.build(refined)
    records = [json.loads(line) for line in (runs / "itest-refine" / "stats.jsonl").open()]
    actors = [r for r in records if r.get("role") == "actor" and r.get("actor/env_steps")]
    assert actors
    if data == "teacher":
        # The pool was the teacher's own experience: the actor acted with the teacher's file,
        # seeing every sensor the arena gave it.
        assert all(r["actor/weights_source"] == "file" for r in actors)
        assert {r["actor/weights_version"] for r in actors} == {TEACHER_VERSION}
        assert all(r["actor/sensor_seen"] == r["actor/sensor_present"] for r in actors)
    else:
        # The student acted: the learner's weights, not the file, with corners hidden from it
        # (about half the steps each, the robot's lidar never).
        assert {r["actor/weights_source"] for r in actors} <= {"broadcast", "latest"}
        last = actors[-1]
        assert last["actor/sensor_seen"][0] == last["actor/sensor_present"][0]
        seen = sum(r["actor/sensor_seen"][1] + r["actor/sensor_seen"][2] for r in actors)
        present = sum(r["actor/sensor_present"][1] + r["actor/sensor_present"][2] for r in actors)
        assert 0.2 * present < seen < 0.8 * present, (seen, present)
    learner = [r for r in records if r.get("role") == "learner"]
    assert {r["learner/mode"] for r in learner} == {"refine"}

    env = VectorArena(256, seed=123)
    obs, _ = env.reset(seed=123)
    scans = torch.as_tensor(obs["scans"])
    before = _gap(teacher, teacher, scans)  # the student's start: the teacher itself
    after = _gap(student, teacher, scans)
    assert before > 0.0
    assert after < 0.5 * before, (before, after)
    # and with every sensor it still answers as the teacher does
    every = torch.ones(scans.shape[0], 3, dtype=torch.bool)
    with torch.no_grad():
        full_gap = float((student(scans, every) - teacher(scans, every)).pow(2).mean())
    assert full_gap < before
    # it got there from the teacher's weights, with small steps: still near them
    assert _distance(student, teacher) < 0.2 * _distance(make_q_network("acc-dp", seed=0), teacher)
