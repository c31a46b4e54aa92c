"""The previous action as an input (late-acc-prev, a variant beside Table I), pure logic over real
torch and a real vector arena: the network, the greedy policy that feeds each row its own last
choice, the actor that records the previous actions of s and s' (the n-step queue included),
the learner's batch and update, the bearing pre-training, and the config that asks for it.
The wire, the replay and the exports have their own tests (test_wire.py, test_replay_storage.py,
test_onnx.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionrl.actors.acting import ActorStep, NetworkPolicy
from fusionrl.actors.nstep import NStepReturns
from fusionrl.arena import VectorArena
from fusionrl.core import wire
from fusionrl.core.config import ActorConfig, LearnerConfig
from fusionrl.core.spec import NUM_ACTIONS, PREV_ACTIONS, PREV_NONE
from fusionrl.core.wire import Transitions
from fusionrl.learner.rules import Batch, DQNConfig, dqn_update, make_optimizer
from fusionrl.learner.step import Learner
from fusionrl.models import make_q_network, parameter_count
from fusionrl.models.networks import VARIANT_PARAMETER_COUNTS
from fusionrl.models.policy import greedy, q_values


def _obs(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, 128, generator=g) * 5.0, torch.ones(n, 3, dtype=torch.bool)


def test_the_variant_is_late_acc_with_the_one_hot_previous_action_after_the_features() -> None:
    net = make_q_network("late-acc-prev", seed=0)
    assert parameter_count(net) == VARIANT_PARAMETER_COUNTS["late-acc-prev"] == 274_311
    assert net.fc1.in_features == 32 * 32 + PREV_ACTIONS
    scans, present = _obs(PREV_ACTIONS)
    every = torch.arange(PREV_ACTIONS)
    q = net(scans[:1].expand(PREV_ACTIONS, -1, -1), present[:1].expand(PREV_ACTIONS, -1), every)
    # the same observation after each of the eight previous actions: eight different rows
    assert torch.unique(q, dim=0).shape[0] == PREV_ACTIONS
    # the same trunk as late-acc: with fc1's last eight columns zeroed, the input is ignored
    with torch.no_grad():
        net.fc1.weight[:, -PREV_ACTIONS:] = 0
    q0 = net(scans, present, torch.zeros(PREV_ACTIONS, dtype=torch.int64))
    assert torch.allclose(q0, net(scans, present, every))


def test_single_prev_reads_the_robots_lidar_and_the_previous_action_only() -> None:
    net = make_q_network("single-prev", seed=0)
    assert parameter_count(net) == VARIANT_PARAMETER_COUNTS["single-prev"] == 268_935
    scans, present = _obs(4, seed=5)
    prev = torch.tensor([0, 2, 6, PREV_NONE])
    blind = scans.clone()
    blind[:, 1:] = 0.0  # the corners' scans change nothing
    assert torch.equal(net(scans, present, prev), net(blind, present, prev))
    assert not torch.equal(net(scans, present, prev), net(scans, present, prev.flip(0)))


def test_a_network_refuses_a_previous_action_it_does_not_read_and_needs_one_it_does() -> None:
    scans, present = _obs(2)
    prev = torch.tensor([0, PREV_NONE])
    with pytest.raises(ValueError, match="late-acc: takes no previous action"):
        make_q_network("late-acc")(scans, present, prev)
    variant = make_q_network("late-acc-prev")
    with pytest.raises(ValueError, match="needs the previous action"):
        variant(scans, present)
    with pytest.raises(ValueError, match="integers"):
        variant(scans, present, prev.float())
    with pytest.raises(ValueError, match=r"\(2,\)"):
        variant(scans, present, prev[:1])


def test_the_variants_pair_pass_is_its_autograd_pass_with_the_previous_actions() -> None:
    net = make_q_network("late-acc-prev", seed=1)
    scans, present = _obs(4, seed=1)
    next_scans, _ = _obs(4, seed=2)
    prev, next_prev = torch.tensor([0, 3, PREV_NONE, 6]), torch.tensor([2, 2, 5, PREV_NONE])
    q, q_next, tape = net.pair_forward(scans, present, next_scans, present, prev, next_prev)
    assert torch.allclose(q, net(scans, present, prev))
    assert torch.allclose(q_next, net(next_scans, present, next_prev))
    grad_q = torch.randn(4, NUM_ACTIONS)
    net.pair_backward(tape, grad_q)
    got = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}
    net.zero_grad()
    (net(scans, present, prev) * grad_q).sum().backward()
    for name, param in net.named_parameters():
        assert param.grad is not None
        assert torch.allclose(got[name], param.grad, atol=1e-6), name


def test_the_greedy_policy_feeds_each_row_its_own_choice_of_the_step_before() -> None:
    net = make_q_network("late-acc-prev", seed=2)
    scans, present = (x.numpy() for x in _obs(5, seed=3))
    fn = greedy(net)
    first = fn(scans, present)
    want_first = q_values(net, scans, present, prev_action=np.full(5, PREV_NONE)).argmax(1)
    np.testing.assert_array_equal(first, want_first)
    second = fn(scans, present)
    np.testing.assert_array_equal(
        second, q_values(net, scans, present, prev_action=first).argmax(1)
    )
    with pytest.raises(ValueError, match="one function per batch"):
        fn(scans[:2], present[:2])


def _actor(prev: bool, n_step: int = 1) -> tuple[ActorStep, VectorArena]:
    env = VectorArena(3, seed=5)
    cfg = ActorConfig(num_envs=3, n_step=n_step)
    step = ActorStep(env, cfg, gamma=0.9, rng=np.random.default_rng(0), prev_action=prev)
    step.reset(seed=5)
    return step, env


def test_the_actor_records_the_previous_actions_of_s_and_s_and_feeds_the_policy() -> None:
    step, env = _actor(True)
    policy = NetworkPolicy(NUM_ACTIONS)
    policy.net = make_q_network("late-acc-prev", seed=0).eval()  # acts greedily at epsilon 0
    seen: list[np.ndarray] = []
    act = policy.act

    def spy(obs: dict[str, np.ndarray], eps: float, rng: np.random.Generator) -> np.ndarray:
        seen.append(np.asarray(obs["prev_action"]).copy())
        return act(obs, 0.0, rng)

    policy.act = spy  # type: ignore[method-assign]
    a = step.step(policy, learner_step=0).transitions
    b = step.step(policy, learner_step=0).transitions
    assert a is not None and b is not None and a.prev_action is not None
    np.testing.assert_array_equal(seen[0], [PREV_NONE] * 3)  # an episode's first state
    np.testing.assert_array_equal(a.prev_action[:, 0], [PREV_NONE] * 3)
    np.testing.assert_array_equal(a.prev_action[:, 1], a.action)  # s' follows the action
    np.testing.assert_array_equal(seen[1], a.action)
    np.testing.assert_array_equal(b.prev_action[:, 0], a.action)
    env.close()
    plain, env = _actor(False)
    out = plain.step(NetworkPolicy(NUM_ACTIONS), learner_step=0).transitions
    assert out is not None and out.prev_action is None
    env.close()


def test_a_new_episode_starts_with_no_previous_action() -> None:
    step, env = _actor(True)
    policy = NetworkPolicy(NUM_ACTIONS)  # random actions
    ended = False
    for _ in range(400):  # the time limit ends every episode well within this
        out = step.step(policy, learner_step=0)
        t = out.transitions
        assert t is not None and t.prev_action is not None
        done = t.terminated | t.truncated
        if done.any():
            ended = True
            np.testing.assert_array_equal(step.prev_action[done], PREV_NONE)
            break
    env.close()
    assert ended


def test_an_n_step_transition_keeps_the_previous_action_of_its_s_and_its_last_s() -> None:
    queue = NStepReturns(1, n=3, gamma=0.9)
    out: list[Transitions] = []
    prev = PREV_NONE
    for k in range(5):
        one = Transitions.empty(1)
        one.action[:] = k
        one.episode_id[:] = 7
        one.episode_step[:] = k
        one.prev_action = np.array([[prev, k]], np.uint8)
        prev = k
        if (got := queue.push(one)) is not None:
            out.append(got)
    rows = [t.prev_action[0].tolist() for t in out]  # type: ignore[index]
    # s_t's previous action, and the action of the step that ends in s_{t+3}
    assert rows == [[PREV_NONE, 2], [0, 3], [1, 4]]


def _wire_batch(n: int, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    t = Transitions.empty(n)
    t.scans_mm[:] = rng.integers(20, wire.MAX_RANGE_MM, t.scans_mm.shape)
    t.next_scans_mm[:] = rng.integers(20, wire.MAX_RANGE_MM, t.scans_mm.shape)
    t.present[:] = True
    t.next_present[:] = True
    t.action[:] = rng.integers(0, NUM_ACTIONS, n)
    t.reward[:] = rng.normal(size=n)
    t.prev_action = rng.integers(0, PREV_ACTIONS, (n, 2)).astype(np.uint8)
    return t


def test_the_learner_trains_the_variant_on_the_batches_previous_actions() -> None:
    t = _wire_batch(32)
    batch = Batch.from_transitions(t)
    assert batch.prev_action is not None and batch.next_prev_action is not None
    np.testing.assert_array_equal(batch.prev_action.numpy(), t.prev_action[:, 0])  # type: ignore[index]
    np.testing.assert_array_equal(batch.next_prev_action.numpy(), t.prev_action[:, 1])  # type: ignore[index]
    # the corner swap leaves the previous actions as they were
    swapped = batch.corners_swapped(torch.ones(32, dtype=torch.bool))
    assert torch.equal(swapped.prev_action, batch.prev_action)  # type: ignore[arg-type]
    online, target = make_q_network("late-acc-prev", seed=0), make_q_network("late-acc-prev")
    target.load_state_dict(online.state_dict())
    opt = make_optimizer(online, lr=1e-3)
    before = online.fc1.weight[:, -PREV_ACTIONS:].clone()
    for cfg in (DQNConfig(), DQNConfig(advantage_alpha=0.9)):
        metrics = dqn_update(online, target, opt, batch, cfg)
        assert np.isfinite(metrics["loss"])
    # the previous action's columns of fc1 learn
    assert not torch.equal(before, online.fc1.weight[:, -PREV_ACTIONS:])
    t.prev_action = None
    with pytest.raises(ValueError, match="carries none"):
        dqn_update(online, target, opt, Batch.from_transitions(t), DQNConfig())


def test_the_config_asks_the_actors_for_it_and_refuses_refinement() -> None:
    assert LearnerConfig(architecture="late-acc-prev").takes_prev_action
    assert not LearnerConfig(architecture="late-acc").takes_prev_action
    with pytest.raises(ValueError, match="mode=refine"):
        LearnerConfig(architecture="late-acc-prev", mode="refine", teacher="t.safetensors")


def test_the_bearing_pre_training_and_the_aux_loss_run_on_the_variant() -> None:
    from fusionrl.learner.pretrain import pretrain_bearing

    cfg = LearnerConfig(architecture="late-acc-prev", aux_weight=1.0, pretrain_bearing_updates=1)
    learner = Learner(cfg, device="cpu")
    g = torch.Generator().manual_seed(0)
    n = 64
    states = (
        (torch.rand(n, 3, 128, generator=g) * 5).numpy(),
        np.ones((n, 3), bool),
        (torch.rand(n, 2, generator=g) * 2 - 1).numpy().astype(np.float32),
    )
    before = learner.state.online.fc1.weight[:, -PREV_ACTIONS:].clone()
    got = pretrain_bearing(learner, states, updates=3, batch_size=16, lr=1e-3)
    assert np.isfinite(got["loss"]) and got["updates"] == 3
    # random previous actions in pre-training: their columns move too
    assert not torch.equal(before, learner.state.online.fc1.weight[:, -PREV_ACTIONS:])
    t = _wire_batch(32, seed=1)
    t.can_robot = np.tile(np.array([[1.0, 0.5]], np.float32), (32, 1))
    metrics = learner.step(Batch.from_transitions(t))
    assert np.isfinite(metrics["aux_loss"]) and metrics["aux_loss"] > 0
