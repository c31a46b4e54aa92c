"""The refinement of Eq. 3 as `fusion refine` wires it: an acc-dp student that starts from its
late-acc teacher regresses the teacher's Q-values through DropPath and ray dropout.

Started from the teacher, the student has exactly the teacher's outputs, so with p = 0 the loss
is ~0 and nothing moves; with DropPath the student sees fewer sensors than the teacher did and
the loss is positive; the teacher never changes.
"""

from __future__ import annotations

import pytest
import torch

from fusionrl.learner.rules import Batch, make_optimizer, refine_update
from fusionrl.models import DropPath, RayDropout, make_q_network


def _batch(n: int = 64, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    scans = torch.rand((n, 3, 128), generator=g) * 3.0 + 0.1  # metres, all rays with an echo
    present = torch.ones((n, 3), dtype=torch.bool)
    return Batch(
        scans=scans,
        present=present,
        action=torch.zeros(n, dtype=torch.int64),
        reward=torch.zeros(n),
        next_scans=scans.clone(),
        next_present=present.clone(),
        terminated=torch.zeros(n, dtype=torch.bool),
        truncated=torch.zeros(n, dtype=torch.bool),
    )


def _student_from_teacher() -> tuple[torch.nn.Module, torch.nn.Module]:
    teacher = make_q_network("late-acc", seed=1).eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    student = make_q_network("acc-dp", seed=2)
    student.load_state_dict(teacher.state_dict())  # same layers and names (Table I: 272,263)
    return student.train(), teacher


def _params(net: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def test_student_from_teacher_has_zero_loss_without_droppath() -> None:
    student, teacher = _student_from_teacher()
    before = _params(student)
    opt = make_optimizer(student, lr=1e-4)
    m = refine_update(
        student,
        teacher,
        opt,
        _batch(),
        droppath=DropPath(0.0),
        ray_dropout=RayDropout(0.0),
        huber_delta=1.0,
    )
    assert m["loss"] < 1e-10
    assert m["avg_max_q"] == pytest.approx(m["teacher_avg_max_q"], abs=1e-6)
    assert m["kept_remote_frac"] == 1.0
    # A zero loss has a zero gradient: the student stays the teacher.
    for a, b in zip(before, _params(student), strict=True):
        torch.testing.assert_close(a, b)


def test_droppath_gives_a_positive_loss_and_the_teacher_stays_frozen() -> None:
    torch.manual_seed(0)
    student, teacher = _student_from_teacher()
    teacher_before = _params(teacher)
    opt = make_optimizer(student, lr=1e-4)
    m = refine_update(
        student,
        teacher,
        opt,
        _batch(),
        droppath=DropPath(0.5).train(),
        ray_dropout=RayDropout(0.0),
        huber_delta=1.0,
    )
    assert m["loss"] > 1e-6
    assert 0.25 < m["kept_remote_frac"] < 0.75  # p = 0.5 on the two remote sensors
    for a, b in zip(teacher_before, _params(teacher), strict=True):
        torch.testing.assert_close(a, b)
    assert all(p.grad is None for p in teacher.parameters())


def test_ray_dropout_alone_gives_a_positive_loss() -> None:
    torch.manual_seed(0)
    student, teacher = _student_from_teacher()
    m = refine_update(
        student,
        teacher,
        make_optimizer(student),
        _batch(),
        droppath=DropPath(0.0),
        ray_dropout=RayDropout(0.025).train(),
        huber_delta=1.0,
    )
    assert m["loss"] > 0.0


def test_refinement_moves_robot_only_outputs_towards_the_teacher() -> None:
    """The point of Eq. 3: with the remote sensors dropped, the student learns to answer as the
    teacher would with all of them."""
    torch.manual_seed(0)
    student, teacher = _student_from_teacher()
    batch = _batch(32)
    robot_only = torch.tensor([[True, False, False]]).expand(32, 3)

    def robot_only_gap() -> float:
        with torch.no_grad():
            diff = student(batch.scans, robot_only) - teacher(batch.scans, batch.present)
        return float(diff.pow(2).mean())

    start = robot_only_gap()
    opt = make_optimizer(student, lr=1e-3)
    for _ in range(15):
        refine_update(
            student,
            teacher,
            opt,
            batch,
            droppath=DropPath(0.5).train(),
            ray_dropout=RayDropout(0.0),
            huber_delta=1.0,
        )
    assert robot_only_gap() < 0.5 * start


def test_fusion_refine_wires_learner_and_actors(tmp_path, monkeypatch) -> None:
    """What `fusion refine` asks of the run, option by option: the learner in mode refine
    (student acc-dp from the teacher) and actors acting greedily with the teacher's weights
    file. Only the mapping is checked here (the run itself stands in); the real command runs
    end to end in tests/integration/test_refine.py."""
    from typer.testing import CliRunner

    from fusionrl.app import refine_cli
    from fusionrl.app.cli import app
    from fusionrl.models import weights

    teacher = tmp_path / "late-acc.safetensors"
    weights.save(
        teacher,
        make_q_network("late-acc", seed=0),
        architecture="late-acc",
        version=3,
        learner_step=10,
    )
    seen = {}

    def fake_run(settings, *, out, resume, json_out, seed=None):
        seen.update(settings=settings, out=out, resume=resume, seed=seed)
        return 0

    monkeypatch.setattr(refine_cli, "_run_refine", fake_run)
    args = [
        "refine",
        "--teacher",
        str(teacher),
        "--updates",
        "500",
        "--samples",
        "20000",
        "--actors",
        "3",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--resume",
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    s = seen["settings"]
    assert (s.learner.mode, s.learner.architecture) == ("refine", "acc-dp")
    assert s.learner.teacher == str(teacher.resolve()) and s.learner.total_updates == 500
    assert (s.learner.droppath_p, s.learner.ray_dropout_p) == (0.5, 0.025)  # Sec. V-B, V-C
    assert s.actor.policy == "greedy" and s.actor.greedy_epsilon == 0.0
    assert s.actor.weights_path == str(teacher.resolve()) and s.actor.architecture == "late-acc"
    assert s.replay.capacity == 20000 and s.cluster.actors == 3 and seen["resume"]
    # A teacher of another architecture is refused before anything starts.
    single = tmp_path / "single.safetensors"
    weights.save(
        single, make_q_network("single", seed=0), architecture="single", version=1, learner_step=0
    )
    bad = CliRunner().invoke(app, ["refine", "--teacher", str(single)])
    assert bad.exit_code == 2 and "late-acc" in bad.output


def test_learner_in_refine_mode_starts_the_student_from_the_teacher(tmp_path) -> None:
    """What `fusion refine` asks of the learner: mode=refine builds an acc-dp student equal to
    the late-acc teacher and keeps the teacher frozen."""
    from fusionrl.core.config import LearnerConfig
    from fusionrl.learner.step import Learner
    from fusionrl.models import weights

    teacher_net = make_q_network("late-acc", seed=4)
    path = tmp_path / "late-acc.safetensors"
    weights.save(path, teacher_net, architecture="late-acc", version=1, learner_step=100)
    cfg = LearnerConfig(mode="refine", architecture="acc-dp", teacher=str(path), device="cpu")
    learner = Learner(cfg, device=torch.device("cpu"))
    online, teacher = learner.state.online, learner.teacher
    batch = _batch(8)
    with torch.no_grad():
        torch.testing.assert_close(
            online(batch.scans, batch.present), teacher_net(batch.scans, batch.present)
        )
    assert teacher is not None and not any(p.requires_grad for p in teacher.parameters())
    assert getattr(online, "architecture", "acc-dp") == "acc-dp"


def test_the_refinement_loads_over_a_recipe_that_pre_trains_its_dqn_runs() -> None:
    # a sweep lays one --config over every job: acc-dp's refinement must load over a recipe
    # whose DQN runs pre-train the trunk on the bearing (it starts from its teacher instead)
    from pathlib import Path

    from fusionrl.core.config import load_settings
    from fusionrl.core.config.presets import refine_recipe

    recipe = Path(__file__).parents[2] / "docs/learning/recipes/bearing10k-swap-aux-w10.toml"
    settings = load_settings(
        recipe,
        refine_recipe("teacher.safetensors", data="student", hide_p=0.5, epsilon=0.05),
        preset="local",
    )
    assert settings.learner.mode == "refine" and settings.learner.pretrain_bearing_updates == 0
    assert not settings.learner.privileged  # no aux loss in a refinement
