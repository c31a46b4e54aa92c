"""The simulator's privileged view end to end, pure logic: the can in the robot's frame, as the
actor records it with each transition (never a policy input), carried by the wire
(FLAG_PRIVILEGED), kept by the n-step queue and the replay (snapshots included), and the
learner's auxiliary loss on it (learner.aux_weight), whose head stays out of the weights."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fusionrl.actors.acting import ActorStep, NetworkPolicy
from fusionrl.actors.nstep import NStepReturns
from fusionrl.arena import VectorArena, world
from fusionrl.core import wire
from fusionrl.core.config import ActorConfig, LearnerConfig
from fusionrl.core.spec import NUM_ACTIONS
from fusionrl.core.wire import KIND_EXPERIENCE, KIND_SAMPLE, Transitions, WireError, decode, encode
from fusionrl.learner.rules import AuxLoss, Batch, DQNConfig, dqn_update, make_optimizer
from fusionrl.learner.step import Learner
from fusionrl.models import make_q_network
from fusionrl.models import weights as model_weights
from fusionrl.replay.snapshot import load_snapshot, write_snapshot
from fusionrl.replay.storage import Storage


def _batch(n: int, *, can: np.ndarray | None, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    b = Transitions.empty(n)
    b.scans_mm[:] = rng.integers(0, wire.MAX_RANGE_MM + 1, b.scans_mm.shape)
    b.next_scans_mm[:] = rng.integers(0, wire.MAX_RANGE_MM + 1, b.scans_mm.shape)
    b.present[:] = True
    b.next_present[:] = True
    b.action[:] = rng.integers(0, NUM_ACTIONS, n)
    b.episode_id[:] = np.arange(n) + 100 * seed
    b.can_robot = can
    return b


def test_the_can_in_the_robot_frame() -> None:
    robot = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, math.pi / 2], [0.0, 0.0, math.pi]])
    can = np.array([[1.0, 0.0], [1.0, 2.0], [0.0, 1.0]])
    got = world.can_in_robot_frame(robot, can)
    # ahead; ahead (the robot faces +y); to the right of a robot facing -x
    np.testing.assert_allclose(got, [[1.0, 0.0], [1.0, 0.0], [0.0, -1.0]], atol=1e-12)


@pytest.mark.parametrize("kind", [KIND_EXPERIENCE, KIND_SAMPLE])
def test_the_wire_carries_the_view_and_a_message_without_it_has_none(kind: int) -> None:
    can = np.array([[0.5, -0.25], [np.nan, np.nan], [2.0, 1.0]], dtype=np.float32)
    data = encode(_batch(3, can=can), kind=kind, sender="a", seq=1)
    assert len(data) == wire.message_bytes(3, sender="a", privileged=True)
    _, got = decode(data)
    np.testing.assert_array_equal(got.can_robot, can)  # NaN rows included
    _, plain = decode(encode(_batch(3, can=None), kind=kind, sender="a", seq=2))
    assert plain.can_robot is None


def test_the_wire_refuses_a_view_out_of_the_arena() -> None:
    can = np.array([[0.5, 1e6]], dtype=np.float32)
    with pytest.raises(WireError) as err:
        decode(encode(_batch(1, can=can), kind=KIND_EXPERIENCE, sender="a", seq=1))
    assert err.value.reason == "bad_can_robot"


def test_concat_fills_a_batch_without_the_view_with_nan() -> None:
    a = _batch(2, can=np.ones((2, 2), np.float32))
    both = Transitions.concat([a, _batch(1, can=None, seed=1)])
    assert both.can_robot is not None and both.can_robot.shape == (3, 2)
    assert np.isnan(both.can_robot[2]).all() and (both.can_robot[:2] == 1).all()
    np.testing.assert_array_equal(both.select(np.array([1])).can_robot, [[1.0, 1.0]])


def test_an_n_step_transition_keeps_its_first_steps_view() -> None:
    queue = NStepReturns(1, n=3, gamma=0.9)
    out = []
    for step in range(5):
        one = _batch(1, can=np.array([[float(step), 0.0]], np.float32), seed=step)
        one.episode_id[:] = 7
        one.episode_step[:] = step
        if (got := queue.push(one)) is not None:
            out.append(got)
    # each n-step row carries the view of its first state, s
    assert [float(t.can_robot[0, 0]) for t in out] == [0.0, 1.0, 2.0]  # type: ignore[index]


def test_the_replay_stores_the_view_and_its_snapshots_keep_it(tmp_path: Path) -> None:
    st = Storage(32)
    st.insert(_batch(4, can=None))
    assert st.all().can_robot is None  # no view stored yet: samples carry none
    st.insert(_batch(2, can=np.array([[0.5, 0.5], [1.0, -1.0]], np.float32), seed=1))
    got = st.all().can_robot
    assert got is not None and np.isnan(got[:4]).all()
    np.testing.assert_array_equal(got[4:], [[0.5, 0.5], [1.0, -1.0]])
    path, _ = write_snapshot(st, tmp_path)
    fresh = Storage(32)
    load_snapshot(path, fresh)
    np.testing.assert_array_equal(fresh.all().can_robot, got)
    # a snapshot from before the view was stored: none
    meta = json.loads((path / "meta.json").read_text())
    for name in ("can_robot_x", "can_robot_y"):
        del meta["lengths"][name]
        (path / f"{name}.npy").unlink()
    (path / "meta.json").write_text(json.dumps(meta))
    old = Storage(32)
    load_snapshot(path, old)
    assert old.all().can_robot is None and old.size == st.size


def test_a_privileged_actor_records_the_view_of_s_and_acts_without_it() -> None:
    env = VectorArena(3, seed=5)
    cfg = ActorConfig(num_envs=3, n_step=1)
    step = ActorStep(env, cfg, gamma=0.9, rng=np.random.default_rng(0), privileged=True)
    step.reset(seed=5)
    robot, can = env.poses()
    want = world.can_in_robot_frame(robot, can).astype(np.float32)
    out = step.step(NetworkPolicy(NUM_ACTIONS), learner_step=0)
    assert out.transitions.can_robot is not None
    np.testing.assert_allclose(out.transitions.can_robot, want, atol=1e-6)
    plain = ActorStep(env, cfg, gamma=0.9, rng=np.random.default_rng(0))
    plain.reset(seed=5)
    assert plain.step(NetworkPolicy(NUM_ACTIONS), learner_step=0).transitions.can_robot is None
    env.close()


def _learning_batch(n: int = 64) -> Batch:
    rng = np.random.default_rng(0)
    t = _batch(n, can=None)
    # the can's side is written into the robot lidar's left half: learnable from the scans
    left = rng.random(n) < 0.5
    t.scans_mm[:, 0, :64] = np.where(left[:, None], 500, 3000)
    can = np.stack([rng.uniform(0.2, 2.0, n), np.where(left, 1.0, -1.0)], 1).astype(np.float32)
    can[:4] = np.nan  # rows without the view are left out
    t.can_robot = can
    return Batch.from_transitions(t)


def test_the_aux_loss_reaches_the_trunk_and_learns_the_side() -> None:
    torch.manual_seed(0)
    net, target = make_q_network("late-acc"), make_q_network("late-acc")
    target.load_state_dict(net.state_dict())
    opt = make_optimizer(net, 3e-4)
    aux = AuxLoss(net, weight=1.0)
    batch = _learning_batch()
    first = dqn_update(net, target, opt, batch, DQNConfig(), aux=aux)
    conv = next(p for name, p in net.named_parameters() if "conv" in name)
    before = conv.detach().clone()
    for _ in range(300):
        last = dqn_update(net, target, opt, batch, DQNConfig(), aux=aux)
    assert last["aux_loss"] < 0.5 * first["aux_loss"]
    assert last["aux_side_acc"] == 1.0
    assert not torch.equal(conv.detach(), before)
    # without aux the metrics say so
    plain = dqn_update(net, target, opt, batch, DQNConfig())
    assert plain["aux_loss"] == 0.0 and plain["aux_side_acc"] == 0.0


def test_the_learner_builds_the_head_only_when_asked_and_exports_the_network_alone() -> None:
    assert Learner(LearnerConfig(architecture="single")).aux is None
    learner = Learner(LearnerConfig(architecture="single", aux_weight=0.5, aux_hidden=16))
    assert learner.aux is not None and learner.aux.weight == 0.5
    metrics = learner.step(_learning_batch())
    assert metrics["aux_loss"] > 0
    loaded = model_weights.from_bytes(learner.next_weights())
    fresh = make_q_network("single")
    fresh.load_state_dict(loaded.state_dict)  # exactly Table I's parameters, no head
    n = sum(p.numel() for p in fresh.parameters())
    assert sum(v.numel() for v in loaded.state_dict.values()) == n


@pytest.mark.parametrize("architecture", ["late-acc", "single", "early-small"])
def test_the_aux_loss_on_the_td_loss_pass_equals_its_own_forward(architecture: str) -> None:
    # batches 1 reads fc1's output from the TD loss's pass (late-acc's fused one, the others'
    # autograd one) and hands its gradient to pair_backward; batches 2 with one minibatch seen
    # runs its own forward over the same rows: one update of each gives the same network
    torch.manual_seed(0)
    nets = [make_q_network(architecture) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    target = make_q_network(architecture)
    target.load_state_dict(nets[0].state_dict())
    batch = _learning_batch()
    assert batch.can_robot is not None
    batch.can_robot[::5] = float("nan")  # rows without the view take no aux gradient
    metrics = []
    for net, batches in zip(nets, (1, 2), strict=True):
        aux = AuxLoss(net, weight=10.0, batches=batches)
        torch.manual_seed(1)
        aux.head = torch.nn.Linear(256, 2)  # the same head in both
        aux.optimizer = torch.optim.Adam(aux.head.parameters(), lr=1e-3)
        opt = make_optimizer(net, 3e-4)
        metrics.append(dqn_update(net, target, opt, batch, DQNConfig(), aux=aux))
    assert metrics[0]["aux_loss"] == pytest.approx(metrics[1]["aux_loss"], rel=1e-5)
    assert metrics[0]["aux_side_acc"] == metrics[1]["aux_side_acc"]
    for (name, a), b in zip(nets[0].named_parameters(), nets[1].parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)


# ---- the privileged turn margin (learner.turn_margin_weight) --------------------------------
CW, CCW = 4, 5  # ACTIONS.index("rotate_cw"), ("rotate_ccw")


def test_the_turn_margin_labels_only_cans_outside_the_robot_lidar() -> None:
    from fusionrl.learner.rules import turn_margin_loss

    can = torch.tensor(
        [
            [-1.0, 0.5],  # behind, on the left: turn ccw
            [-1.0, -0.5],  # behind, on the right: turn cw
            [1.0, 0.2],  # ahead: no label
            [float("nan"), float("nan")],  # no view: no label
        ]
    )
    q = torch.zeros(4, 7)
    loss, grad, share = turn_margin_loss(q, can, 0.8, math.pi / 2)
    assert share.item() == pytest.approx(0.5)
    assert loss.item() == pytest.approx(2 * 0.8 / 4)
    assert grad[0, CW].item() == pytest.approx(0.25) and grad[0, CCW].item() == pytest.approx(-0.25)
    assert grad[1, CCW].item() == pytest.approx(0.25) and grad[1, CW].item() == pytest.approx(-0.25)
    assert torch.count_nonzero(grad[2:]) == 0
    assert torch.count_nonzero(grad[:, [0, 1, 2, 3, 6]]) == 0  # the two turns only


def test_a_turn_margin_already_kept_costs_nothing() -> None:
    from fusionrl.learner.rules import turn_margin_loss

    q = torch.zeros(1, 7)
    q[0, CCW] = 1.0
    loss, grad, _ = turn_margin_loss(q, torch.tensor([[-1.0, 0.5]]), 0.8, math.pi / 2)
    assert loss.item() == 0.0 and torch.count_nonzero(grad) == 0


def test_the_turn_margin_trains_the_network_to_turn_towards_the_can() -> None:
    torch.manual_seed(0)
    net, target = make_q_network("late-acc"), make_q_network("late-acc")
    target.load_state_dict(net.state_dict())
    opt = make_optimizer(net, 3e-4)
    batch = _learning_batch()
    assert batch.can_robot is not None
    batch.can_robot[:, 0] = -batch.can_robot[:, 0].abs() - 0.05  # every can behind
    cfg = DQNConfig(turn_weight=1.0, turn_margin=0.8)
    first = dqn_update(net, target, opt, batch, cfg)
    assert first["turn_share"] == pytest.approx(60 / 64)  # 4 rows have no view
    assert first["turn_loss"] > 0
    for _ in range(200):
        last = dqn_update(net, target, opt, batch, cfg)
    assert last["turn_loss"] < 0.2 * first["turn_loss"]
    with torch.no_grad():
        q = net(batch.scans, batch.present)
    towards = torch.where(batch.can_robot[:, 1] > 0, CCW, CW)
    away = torch.where(batch.can_robot[:, 1] > 0, CW, CCW)
    gap = q.gather(1, towards.view(-1, 1)) - q.gather(1, away.view(-1, 1))
    assert (gap > 0).float().mean() > 0.9


def test_the_learner_config_asks_for_the_view_for_either_privileged_loss() -> None:
    assert not LearnerConfig().privileged
    assert LearnerConfig(aux_weight=1.0).privileged
    assert LearnerConfig(turn_margin_weight=1.0).privileged
    with pytest.raises(ValueError, match="turn_margin_min_deg"):
        LearnerConfig(turn_margin_min_deg=200)
