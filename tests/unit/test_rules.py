"""The double-DQN rule (Eq. 2 + double Q) and the refinement rule (Eq. 3) on hand-made batches."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from torch import nn

from fusionrl.core.wire import Transitions
from fusionrl.learner.bench import synthetic_batch
from fusionrl.learner.rules import (
    Batch,
    DQNConfig,
    advantage_learning_target,
    double_dqn_target,
    dqn_update,
    hard_update,
    make_optimizer,
    pseudo_huber,
    refine_update,
    soft_update,
)
from fusionrl.models import DropPath, RayDropout, make_q_network
from fusionrl.models.networks import PairPath


class TableQ(PairPath):
    """Q(s, .) = table[s] where the state index s is written in scans[:, 0, 0]."""

    def __init__(self, table: list[list[float]]) -> None:
        super().__init__()
        self.table = nn.Parameter(torch.tensor(table, dtype=torch.float32))
        self.seen_present: list[torch.Tensor] = []
        self.seen_scans: list[torch.Tensor] = []

    def forward(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        self.seen_present.append(present.clone())
        self.seen_scans.append(scans.clone())
        return self.table[scans[:, 0, 0].long()]


def _batch(
    states: list[int],
    actions: list[int],
    rewards: list[float],
    next_states: list[int],
    terminated: list[bool],
    truncated: list[bool] | None = None,
) -> Batch:
    b = len(states)

    def scans(idx: list[int]) -> torch.Tensor:
        s = torch.zeros(b, 3, 128)
        s[:, 0, 0] = torch.tensor(idx, dtype=torch.float32)
        return s

    return Batch(
        scans=scans(states),
        present=torch.ones(b, 3, dtype=torch.bool),
        action=torch.tensor(actions, dtype=torch.int64),
        reward=torch.tensor(rewards, dtype=torch.float32),
        next_scans=scans(next_states),
        next_present=torch.ones(b, 3, dtype=torch.bool),
        terminated=torch.tensor(terminated),
        truncated=torch.tensor(truncated or [False] * b),
    )


def test_pseudo_huber_values() -> None:
    e = torch.tensor([0.0, 1.0, -3.0, 100.0])
    expected = [0.0, math.sqrt(2) - 1, math.sqrt(10) - 1, math.sqrt(1 + 1e4) - 1]
    torch.testing.assert_close(pseudo_huber(e, 1.0), torch.tensor(expected))
    # delta scales: delta^2 (sqrt(1 + (e/delta)^2) - 1); small errors ~ e^2 / 2
    expected_2 = torch.tensor([4 * (math.sqrt(2) - 1)])
    torch.testing.assert_close(pseudo_huber(torch.tensor([2.0]), 2.0), expected_2)
    assert abs(pseudo_huber(torch.tensor([1e-3]), 1.0).item() - 0.5e-6) < 1e-9


def test_double_dqn_target_by_hand() -> None:
    q_online = torch.tensor([[1.0, 5.0, 2.0], [9.0, 0.0, 1.0], [0.0, 0.0, 3.0]])
    q_target = torch.tensor([[7.0, 2.0, 4.0], [1.0, 8.0, 6.0], [5.0, 5.0, -1.0]])
    r = torch.tensor([1.0, 0.5, -1.0])
    term = torch.tensor([False, False, True])
    y = double_dqn_target(q_online, q_target, r, term, 0.9)
    # online picks a' = 1, 0, 2; target values them 2, 1, (terminated: no bootstrap)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 2.0, 0.5 + 0.9 * 1.0, -1.0]))
    # plain DQN takes the target's own max instead
    y_max = double_dqn_target(q_online, q_target, r, term, 0.9, double=False)
    torch.testing.assert_close(y_max, torch.tensor([1.0 + 0.9 * 7.0, 0.5 + 0.9 * 8.0, -1.0]))


def test_dqn_update_loss_metrics_and_step_by_hand() -> None:
    online = TableQ([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    target = TableQ([[0.5, 0.5], [10.0, 20.0], [-2.0, 6.0]])
    opt = torch.optim.SGD(online.parameters(), lr=0.1)
    # s=0 a=1 r=1 s'=1 (online picks a'=0 -> target 10); s=2 a=0 r=0 s'=2 terminated;
    # s=1 a=0 r=2 s'=2 truncated (still bootstraps: online picks a'=1 -> target 6)
    batch = _batch(
        [0, 2, 1], [1, 0, 0], [1.0, 0.0, 2.0], [1, 2, 2], [False, True, False], [False, False, True]
    )
    m = dqn_update(
        online, target, opt, batch, DQNConfig(gamma=0.5, huber_delta=1.0, grad_norm=True)
    )
    y = torch.tensor([1.0 + 0.5 * 10.0, 0.0, 2.0 + 0.5 * 6.0])
    q_taken = torch.tensor([2.0, 0.0, 3.0])
    td = y - q_taken
    loss = (torch.sqrt(1 + td**2) - 1).mean()
    assert m["loss"] == pytest.approx(loss.item(), rel=1e-6)
    assert m["avg_max_q"] == pytest.approx((2.0 + 4.0 + 3.0) / 3)
    assert m["avg_target"] == pytest.approx(y.mean().item())
    assert m["avg_q_taken"] == pytest.approx(q_taken.mean().item())
    assert m["td_abs"] == pytest.approx(td.abs().mean().item())
    # d loss / d Q(s,a) = -(td / sqrt(1 + td^2)) / B on the taken entries only
    grad = -(td / torch.sqrt(1 + td**2)) / 3
    expected = torch.tensor([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    expected[0, 1] -= 0.1 * grad[0]
    expected[2, 0] -= 0.1 * grad[1]
    expected[1, 0] -= 0.1 * grad[2]
    torch.testing.assert_close(online.table.detach(), expected)
    assert m["grad_norm"] == pytest.approx(grad.norm().item(), rel=1e-5)
    # the target network is untouched by the update
    before = torch.tensor([[0.5, 0.5], [10.0, 20.0], [-2.0, 6.0]])
    torch.testing.assert_close(target.table.detach(), before)


def test_per_sample_discount_replaces_gamma() -> None:
    q_online = torch.tensor([[1.0, 5.0], [9.0, 0.0], [0.0, 3.0]])
    q_target = torch.tensor([[7.0, 2.0], [1.0, 8.0], [5.0, -1.0]])
    r = torch.tensor([1.0, 0.5, -1.0])
    term = torch.tensor([False, False, True])
    discount = torch.tensor([0.5, 0.25, 0.9])  # e.g. gamma^k of k-step returns
    y = double_dqn_target(q_online, q_target, r, term, 0.99, discount=discount)
    # online picks a' = 1, 0, 1; the target values them 2, 1, (terminated: no bootstrap)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.5 * 2.0, 0.5 + 0.25 * 1.0, -1.0]))
    # dqn_update passes batch.discount on: its targets are those y; None means cfg.gamma
    online = TableQ([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    target = TableQ([[0.5, 0.5], [10.0, 20.0], [-2.0, 6.0]])
    batch = _batch([0, 2, 1], [1, 0, 0], [1.0, 0.0, 2.0], [1, 2, 2], [False, False, False])
    cfg = DQNConfig(gamma=0.5)
    sgd = torch.optim.SGD(online.parameters(), lr=0.0)
    plain = dqn_update(online, target, sgd, batch, cfg)["avg_target"]
    # online picks a' = 0, 1, 1 on s' = 1, 2, 2 -> the target values 10, 6, 6
    assert plain == pytest.approx((1.0 + 0.5 * 10 + 0.0 + 0.5 * 6 + 2.0 + 0.5 * 6) / 3)
    batch.discount = torch.tensor([0.1, 0.2, 0.3])
    discounted = dqn_update(online, target, sgd, batch, cfg)["avg_target"]
    assert discounted == pytest.approx((1.0 + 0.1 * 10 + 0.0 + 0.2 * 6 + 2.0 + 0.3 * 6) / 3)
    assert batch.to("cpu").discount is not None
    batch.discount = None
    assert batch.to("cpu").discount is None


def test_advantage_learning_target_by_hand() -> None:
    y = torch.tensor([1.0, 2.0, -0.5])
    q_target = torch.tensor([[0.5, 0.2, 0.0], [0.1, 0.4, 0.3], [-1.0, -3.0, -2.0]])
    action = torch.tensor([1, 1, 2])
    got = advantage_learning_target(y, q_target, action, 0.5)
    # the taken action's gap to the best: 0.3, 0 (it is the best), 1.0
    torch.testing.assert_close(got, torch.tensor([1.0 - 0.15, 2.0, -0.5 - 0.5]))
    torch.testing.assert_close(advantage_learning_target(y, q_target, action, 0.0), y)


def test_dqn_update_with_advantage_learning_uses_the_targets_gap_at_s() -> None:
    online = TableQ([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    target = TableQ([[0.5, 1.5], [10.0, 20.0], [-2.0, 6.0]])
    sgd = torch.optim.SGD(online.parameters(), lr=0.0)
    # s=0 a=0 (target's gap at s: 1.5 - 0.5 = 1); s=2 a=1 (the target's best: gap 0);
    # s=1 a=0 (gap 10)
    batch = _batch([0, 2, 1], [0, 1, 0], [1.0, 0.0, 2.0], [1, 2, 2], [False, True, False])
    plain = dqn_update(online, target, sgd, batch, DQNConfig(gamma=0.5))["avg_target"]
    # online picks a' = 0 on s'=1 (target 10), s'=2 is terminal, a' = 1 on s'=2 (target 6)
    y = [1.0 + 0.5 * 10, 0.0, 2.0 + 0.5 * 6]
    assert plain == pytest.approx(sum(y) / 3)
    al = dqn_update(online, target, sgd, batch, DQNConfig(gamma=0.5, advantage_alpha=0.25))
    assert al["avg_target"] == pytest.approx((y[0] - 0.25 * 1 + y[1] + y[2] - 0.25 * 10) / 3)
    with pytest.raises(ValueError, match="advantage_alpha"):
        DQNConfig(advantage_alpha=1.0)


def test_dqn_update_learns_a_fixed_batch() -> None:
    torch.manual_seed(0)
    online = make_q_network("late-acc", seed=0)
    target = copy.deepcopy(online)
    opt = make_optimizer(online, lr=1e-3)
    g = torch.Generator().manual_seed(0)
    b = 16
    batch = Batch(
        scans=torch.rand(b, 3, 128, generator=g) * 5,
        present=torch.ones(b, 3, dtype=torch.bool),
        action=torch.randint(0, 7, (b,), generator=g),
        reward=torch.randn(b, generator=g),
        next_scans=torch.rand(b, 3, 128, generator=g) * 5,
        next_present=torch.ones(b, 3, dtype=torch.bool),
        terminated=torch.ones(b, dtype=torch.bool),  # y = r: a pure regression
        truncated=torch.zeros(b, dtype=torch.bool),
    )
    first = dqn_update(online, target, opt, batch)["loss"]
    for _ in range(30):
        last = dqn_update(online, target, opt, batch)["loss"]
    assert last < 0.2 * first


def test_refine_update_regresses_teacher_with_droppath_on_student_only() -> None:
    teacher = TableQ([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    student = TableQ([[0.0, 2.0, 5.0], [1.0, 1.0, 1.0]])
    opt = torch.optim.SGD(student.parameters(), lr=0.0)
    batch = _batch([0, 1], [0, 0], [0.0, 0.0], [0, 0], [False, False])
    torch.manual_seed(0)
    dp = DropPath(p=1.0).train()  # every remote sensor dropped: visible in what the nets saw
    rd = RayDropout(p=0.0).train()
    m = refine_update(student, teacher, opt, batch, droppath=dp, ray_dropout=rd, huber_delta=None)
    err = torch.tensor([[-1.0, 0.0, 2.0], [1.0, 1.0, 1.0]])
    assert m["loss"] == pytest.approx((err**2).mean().item())  # Eq. 3: squared error, all actions
    assert m["avg_max_q"] == pytest.approx((5.0 + 1.0) / 2)
    assert m["teacher_avg_max_q"] == pytest.approx((3.0 + 0.0) / 2)
    assert m["kept_remote_frac"] == 0.0
    assert teacher.seen_present[0].all()  # the teacher sees every sensor
    assert torch.equal(student.seen_present[0], torch.tensor([[True, False, False]] * 2))
    assert teacher.table.grad is None
    m2 = refine_update(student, teacher, opt, batch, droppath=dp, ray_dropout=rd, huber_delta=1.0)
    assert m2["loss"] == pytest.approx(pseudo_huber(err, 1.0).mean().item(), rel=1e-6)


def test_refine_update_ray_dropout_reaches_student_only() -> None:
    teacher = TableQ([[0.0] * 7])
    student = TableQ([[0.0] * 7])
    batch = _batch([0], [0], [0.0], [0], [False])
    batch.scans[:, :, 1:] = 3.0
    refine_update(
        student,
        teacher,
        torch.optim.SGD(student.parameters(), lr=0.0),
        batch,
        droppath=DropPath(0.0),
        ray_dropout=RayDropout(1.0).train(),
    )
    assert (student.seen_scans[0] == 0).all()
    assert (teacher.seen_scans[0][:, :, 1:] == 3.0).all()


def test_refine_with_identical_nets_and_no_dropout_is_zero_loss() -> None:
    teacher = make_q_network("late-acc", seed=0).eval()
    student = make_q_network("acc-dp")
    student.load_state_dict(teacher.state_dict())
    g = torch.Generator().manual_seed(1)
    batch = _batch([0, 0, 0, 0], [0] * 4, [0.0] * 4, [0] * 4, [False] * 4)
    batch.scans = torch.rand(4, 3, 128, generator=g) * 5
    m = refine_update(
        student,
        teacher,
        make_optimizer(student),
        batch,
        droppath=DropPath(0.0),
        ray_dropout=RayDropout(0.0),
    )
    assert m["loss"] == pytest.approx(0.0, abs=1e-12)


def test_soft_and_hard_update() -> None:
    online = TableQ([[2.0, 4.0]])
    target = TableQ([[0.0, 0.0]])
    soft_update(target, online, 0.25)
    torch.testing.assert_close(target.table.detach(), torch.tensor([[0.5, 1.0]]))
    soft_update(target, online, 1.0)
    torch.testing.assert_close(target.table.detach(), online.table.detach())
    a, b = make_q_network("late-conv", seed=0), make_q_network("late-conv", seed=1)
    hard_update(b, a)
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))
    with pytest.raises(ValueError, match="tau must lie in"):
        soft_update(target, online, 0.0)


def test_soft_update_of_packed_networks_moves_every_parameter_the_network_uses() -> None:
    """The learner's case: make_optimizer packs the online network into one flat buffer, and
    soft_update packs the target on first use and takes one lerp_ over the two buffers."""
    from fusionrl.learner.optimizer import packed

    online = make_q_network("late-acc", seed=0)
    target = make_q_network("late-acc", seed=1)
    make_optimizer(online)
    assert packed(online) is not None and packed(target) is None
    online_before = copy.deepcopy(online.state_dict())
    expected = copy.deepcopy(target.state_dict())
    scans = torch.rand(4, 3, 128) * 3.0
    present = torch.ones(4, 3, dtype=torch.bool)
    buffers = []
    for tau in (0.25, 0.5):
        soft_update(target, online, tau)
        buffers.append(packed(target))
        assert buffers[-1] is not None  # the flat path ran: the target is packed now
        for name, value in online.state_dict().items():
            expected[name] = torch.lerp(expected[name], value, tau)
        got = target.state_dict()
        for name in expected:
            torch.testing.assert_close(got[name], expected[name], rtol=0, atol=1e-7)
        # what the target computes is what its weights say (the parameters view the buffer)
        reference = make_q_network("late-acc", seed=2)
        reference.load_state_dict(expected)
        with torch.no_grad():
            torch.testing.assert_close(target(scans, present), reference(scans, present))
    assert buffers[0] is buffers[1]  # the second update reused the buffer
    for name, value in online.state_dict().items():
        assert torch.equal(value, online_before[name])  # the online network is not touched


def test_make_optimizer_is_rmsprop_lr_1e4() -> None:
    from fusionrl.learner.optimizer import FusedRMSprop
    from fusionrl.learner.rules import RMSPROP_ALPHA, RMSPROP_EPS
    from fusionrl.learner.rules import FusedRMSprop as reexported

    opt = make_optimizer(make_q_network("single"))
    assert isinstance(opt, FusedRMSprop) and reexported is FusedRMSprop
    group = opt.param_groups[0]
    assert group["lr"] == 1e-4 and group["eps"] == RMSPROP_EPS == 1e-5
    assert group["alpha"] == RMSPROP_ALPHA == 0.9
    with pytest.raises(ValueError, match="lr must be > 0"):
        make_optimizer(make_q_network("single"), lr=0.0)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="gamma"):
        DQNConfig(gamma=1.5)
    with pytest.raises(ValueError, match="huber_delta"):
        DQNConfig(huber_delta=0.0)


def test_batch_from_transitions_converts_mm_to_metres() -> None:
    t = Transitions.empty(2)
    t.scans_mm[:] = 1500
    t.next_scans_mm[0, 1, 3] = 5600
    t.present[:] = True
    t.action[:] = [3, 6]
    t.reward[:] = [1.0, -0.5]
    t.terminated[:] = [True, False]
    t.truncated[:] = [False, True]
    b = Batch.from_transitions(t, "cpu")
    assert b.scans.dtype == torch.float32 and b.scans.shape == (2, 3, 128)
    torch.testing.assert_close(b.scans, torch.full((2, 3, 128), 1.5))
    assert b.next_scans[0, 1, 3].item() == pytest.approx(5.6)
    assert b.action.dtype == torch.int64 and b.action.tolist() == [3, 6]
    assert b.present.dtype == torch.bool and b.terminated.tolist() == [True, False]
    assert b.truncated.tolist() == [False, True] and len(b) == 2
    assert np.allclose(b.reward.numpy(), [1.0, -0.5])


def test_bench_learner_json_is_one_object() -> None:
    import json

    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    before = torch.get_num_threads()
    args = [
        "bench",
        "learner",
        "--json",
        "--architecture",
        "single",
        "--rounds",
        "1",
        "--per-round",
        "2",
        "--warmup",
        "1",
        "--threads",
        "1",
    ]
    result = CliRunner().invoke(app, args)
    torch.set_num_threads(before)
    assert result.exit_code == 0, result.output
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("{")]
    out = json.loads(lines[-1])
    r = out["architectures"]["single"]
    assert r["parameters"] == 266_887 and r["updates_per_s"]["best"] > 0
    assert set(r["inference_samples_per_s"]) == {"64", "256"}
    # the arithmetic limit is the update's FLOPs at the measured GEMM rate
    assert out["reference_gemm_gflop_per_s"] > 0
    limit = out["reference_gemm_gflop_per_s"] * 1e3 / r["mflop_per_update"]
    assert r["arithmetic_limit_updates_per_s"] == pytest.approx(limit, rel=0.01)
    assert r["fraction_of_arithmetic_limit"] == pytest.approx(
        r["updates_per_s"]["best"] / r["arithmetic_limit_updates_per_s"], abs=0.002
    )
    assert r["mflop_per_update"] > 50
    bad = CliRunner().invoke(app, ["bench", "learner", "--architecture", "late-sum"])
    assert bad.exit_code == 2


def test_bench_learner_times_a_presets_update_with_the_learners_threads() -> None:
    import json

    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    before = torch.get_num_threads()
    tiny = ["--architecture", "late-acc", "--rounds", "1", "--per-round", "2", "--warmup", "1"]
    runs = {}
    for name, extra in (
        ("default", ["--threads", "1"]),
        ("recipe", ["--preset", "local", "--set", "learner.demo_margin_weight=1.0"]),
    ):
        result = CliRunner().invoke(app, ["bench", "learner", "--json", *tiny, *extra])
        assert result.exit_code == 0, result.output
        runs[name] = json.loads([ln for ln in result.stdout.splitlines() if ln.startswith("{")][-1])
    torch.set_num_threads(before)
    recipe = runs["recipe"]
    assert recipe["recipe"] == "preset local --set learner.demo_margin_weight=1.0"
    assert runs["default"]["recipe"] == "default"
    assert recipe["threads"] == 1  # learner.threads, what the learner runs with
    late, base = recipe["architectures"]["late-acc"], runs["default"]["architectures"]["late-acc"]
    # the local preset's advantage learning adds a target forward on s: more FLOPs per update
    assert late["mflop_per_update"] > 1.1 * base["mflop_per_update"]
    assert late["cpu_ms_per_update"] > 0
    bad = CliRunner().invoke(
        app, ["bench", "learner", "--preset", "local", "--set", "learner.gamma=2"]
    )
    assert bad.exit_code == 2 and "learner.gamma" in bad.output


def test_the_benchs_batch_marks_demonstrations_only_when_asked() -> None:
    assert synthetic_batch(32, torch.device("cpu")).demo is None
    marks = synthetic_batch(32, torch.device("cpu"), demo_share=0.08).demo
    assert marks is not None and marks.dtype == torch.bool and 1 <= int(marks.sum()) < 16


def test_td_loss_equals_pseudo_huber_and_autograd_gradient() -> None:
    from fusionrl.learner.rules import td_loss

    g = torch.Generator().manual_seed(3)
    q = (torch.randn(16, 7, generator=g, dtype=torch.float64) * 3).requires_grad_(True)
    action = torch.randint(0, 7, (16,), generator=g)
    y = torch.randn(16, generator=g, dtype=torch.float64) * 3
    for delta in (1.0, 2.5):
        loss, q_taken, td = td_loss(q, action, y, delta)
        (grad,) = torch.autograd.grad(loss * 1.7, q)
        q_ref = q.detach().clone().requires_grad_(True)
        taken_ref = q_ref.gather(1, action.view(-1, 1)).squeeze(1)
        loss_ref = pseudo_huber(y - taken_ref, delta).mean()
        (grad_ref,) = torch.autograd.grad(loss_ref * 1.7, q_ref)
        torch.testing.assert_close(loss, loss_ref)
        torch.testing.assert_close(grad, grad_ref)
        torch.testing.assert_close(q_taken, taken_ref.detach())
        torch.testing.assert_close(td, y - taken_ref.detach())
        assert not q_taken.requires_grad and not td.requires_grad
        assert int((grad != 0).sum()) == 16  # one taken action per row


def test_pair_backward_accumulates_like_backward() -> None:
    net = make_q_network("acc-dp", seed=2)
    batch = synthetic_batch(4, torch.device("cpu"), seed=1)
    q, _, tape = net.pair_forward(batch.scans, batch.present, batch.next_scans, batch.next_present)
    assert not q.requires_grad
    grad_q = torch.randn(4, 7)
    net.pair_backward(tape, grad_q)
    once = [p.grad.clone() for p in net.parameters()]
    net.pair_backward(tape, grad_q)
    for p, g in zip(net.parameters(), once, strict=True):
        torch.testing.assert_close(p.grad, 2 * g)
    assert all(bool(g.abs().sum() > 0) for g in once)


def test_bench_learner_profile_prints_the_aten_table() -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    before = torch.get_num_threads()
    args = ["bench", "learner", "--profile", "--architecture", "acc-dp", "--threads", "1"]
    result = CliRunner().invoke(app, args)
    torch.set_num_threads(before)
    assert result.exit_code == 0, result.output
    assert "acc-dp: 50 updates, batch 32, 1 threads" in result.stdout
    # the hand-written path's kernels, with 50 updates' worth of calls
    for op in ("aten::convolution_backward", "aten::_fused_adam_", "aten::addmm"):
        assert op in result.stdout, op


def test_the_learning_rate_anneals_linearly_to_its_final_value() -> None:
    from fusionrl.learner.rules import learning_rate, set_learning_rate

    assert learning_rate(500, lr=3e-4, lr_final=None, total_updates=1000) == 3e-4
    assert learning_rate(0, lr=3e-4, lr_final=1e-4, total_updates=1000) == pytest.approx(3e-4)
    assert learning_rate(500, lr=3e-4, lr_final=1e-4, total_updates=1000) == pytest.approx(2e-4)
    assert learning_rate(2000, lr=3e-4, lr_final=1e-4, total_updates=1000) == pytest.approx(1e-4)
    # a warm-up of 100 updates: lr / 100 at the first, lr at the 100th and after, annealed
    warm = {"lr": 3e-4, "lr_final": 1e-4, "total_updates": 1000, "warmup_updates": 100}
    assert learning_rate(0, **warm) == pytest.approx(3e-6)
    assert learning_rate(49, **warm) == pytest.approx(0.5 * (3e-4 - 2e-4 * 49 / 1000))
    assert learning_rate(99, **warm) == pytest.approx(3e-4 - 2e-4 * 99 / 1000)
    assert learning_rate(500, **warm) == pytest.approx(2e-4)
    assert learning_rate(10, lr=1e-4, lr_final=None, total_updates=1000, warmup_updates=20) == (
        pytest.approx(1e-4 * 11 / 20)
    )
    net = torch.nn.Linear(2, 2)
    opt = torch.optim.RMSprop(net.parameters(), lr=1.0)
    set_learning_rate(opt, 0.25)
    assert [g["lr"] for g in opt.param_groups] == [0.25]


def test_importance_weights_scale_loss_and_gradient_by_hand() -> None:
    # the by-hand step of test_dqn_update_loss_metrics_and_step_by_hand, with IS weights
    online = TableQ([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    target = TableQ([[0.5, 0.5], [10.0, 20.0], [-2.0, 6.0]])
    opt = torch.optim.SGD(online.parameters(), lr=0.1)
    batch = _batch(
        [0, 2, 1], [1, 0, 0], [1.0, 0.0, 2.0], [1, 2, 2], [False, True, False], [False, False, True]
    )
    w = torch.tensor([1.0, 0.25, 0.5])
    batch.weight = w
    td_abs = torch.full((3,), -1.0)
    m = dqn_update(online, target, opt, batch, DQNConfig(gamma=0.5), td_abs_out=td_abs)
    y = torch.tensor([1.0 + 0.5 * 10.0, 0.0, 2.0 + 0.5 * 6.0])
    td = y - torch.tensor([2.0, 0.0, 3.0])
    assert m["loss"] == pytest.approx((w * (torch.sqrt(1 + td**2) - 1)).mean().item(), rel=1e-6)
    assert m["td_abs"] == pytest.approx(td.abs().mean().item())  # unweighted, as before
    torch.testing.assert_close(td_abs, td.abs())  # the new priorities, before the step
    grad = -w * (td / torch.sqrt(1 + td**2)) / 3
    expected = torch.tensor([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    expected[0, 1] -= 0.1 * grad[0]
    expected[2, 0] -= 0.1 * grad[1]
    expected[1, 0] -= 0.1 * grad[2]
    torch.testing.assert_close(online.table.detach(), expected)


def test_weighted_td_loss_equals_autograd_and_unit_weights_change_nothing() -> None:
    from fusionrl.learner.rules import pseudo_huber_td, td_loss

    g = torch.Generator().manual_seed(4)
    q = (torch.randn(16, 7, generator=g, dtype=torch.float64) * 3).requires_grad_(True)
    action = torch.randint(0, 7, (16,), generator=g)
    y = torch.randn(16, generator=g, dtype=torch.float64) * 3
    w = torch.rand(16, generator=g, dtype=torch.float64)
    for delta in (1.0, 2.5):
        loss, _, _ = td_loss(q, action, y, delta, w)
        (grad,) = torch.autograd.grad(loss * 1.7, q)
        q_ref = q.detach().clone().requires_grad_(True)
        taken_ref = q_ref.gather(1, action.view(-1, 1)).squeeze(1)
        loss_ref = (w * pseudo_huber(y - taken_ref, delta)).mean()
        (grad_ref,) = torch.autograd.grad(loss_ref * 1.7, q_ref)
        torch.testing.assert_close(loss, loss_ref)
        torch.testing.assert_close(grad, grad_ref)
        # weights of 1 are the uniform path exactly
        plain = pseudo_huber_td(q.detach(), action, y, delta)
        ones = pseudo_huber_td(q.detach(), action, y, delta, torch.ones(16, dtype=torch.float64))
        for a, b in zip(plain, ones, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_weights_work_with_advantage_learning() -> None:
    online = TableQ([[1.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    target = TableQ([[0.5, 1.5], [10.0, 20.0], [-2.0, 6.0]])
    sgd = torch.optim.SGD(online.parameters(), lr=0.0)
    batch = _batch([0, 2, 1], [0, 1, 0], [1.0, 0.0, 2.0], [1, 2, 2], [False, True, False])
    batch.weight = torch.tensor([0.5, 1.0, 0.25])
    td_abs = torch.empty(3)
    cfg = DQNConfig(gamma=0.5, advantage_alpha=0.25)
    m = dqn_update(online, target, sgd, batch, cfg, td_abs_out=td_abs)
    y = torch.tensor([1.0 + 0.5 * 10 - 0.25 * 1, 0.0, 2.0 + 0.5 * 6 - 0.25 * 10])
    td = y - torch.tensor([1.0, 4.0, 3.0])
    torch.testing.assert_close(td_abs, td.abs())
    loss = (batch.weight * (torch.sqrt(1 + td**2) - 1)).mean()
    assert m["loss"] == pytest.approx(loss.item(), rel=1e-6)


def test_batch_takes_the_replays_importance_weights() -> None:
    t = Transitions.empty(3)
    assert Batch.from_transitions(t).weight is None
    t.sample_index = np.arange(3, dtype=np.uint64)
    t.sample_weight = np.array([1.0, 0.5, 0.25], np.float32)
    b = Batch.from_transitions(t)
    assert b.weight is not None and b.weight.tolist() == [1.0, 0.5, 0.25]
    assert b.to("cpu").weight is not None
