"""Demonstrations end to end, pure logic: the guide marks the scripted controller's own
actions, the n-step queue keeps the first step's mark, the wire carries it (FLAG_DEMO) and the
replay stores it, snapshots included; the learner's large-margin loss (DQfD) on them."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fusionrl.actors.guide import Guide
from fusionrl.actors.nstep import NStepReturns
from fusionrl.arena import VectorArena
from fusionrl.core import wire
from fusionrl.core.wire import KIND_EXPERIENCE, KIND_SAMPLE, Transitions, WireError, decode, encode
from fusionrl.learner.rules import Batch, DQNConfig, dqn_update, make_optimizer, margin_loss
from fusionrl.models import make_q_network
from fusionrl.replay.snapshot import load_snapshot, write_snapshot
from fusionrl.replay.storage import Storage


def _batch(n: int, *, demo: np.ndarray | None, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    b = Transitions.empty(n)
    b.scans_mm[:] = rng.integers(0, wire.MAX_RANGE_MM + 1, b.scans_mm.shape)
    b.next_scans_mm[:] = rng.integers(0, wire.MAX_RANGE_MM + 1, b.scans_mm.shape)
    b.present[:] = True
    b.next_present[:] = True
    b.action[:] = rng.integers(0, wire.NUM_ACTIONS, n)
    b.episode_id[:] = np.arange(n)
    b.demo = demo
    return b


def test_the_guide_marks_only_the_controllers_own_actions() -> None:
    k = 6
    arena = VectorArena(k)
    arena.reset(seed=0)
    robot, can = arena.poses()
    driven = Guide(k, episode_p=1.0, epsilon=0.0, until_updates=None, rng=np.random.default_rng(0))
    driven.new_episodes(np.arange(k), robot, can, learner_step=0)
    driven.override(np.zeros(k, dtype=np.int64), robot)
    assert driven.expert.all()
    noisy = Guide(k, episode_p=1.0, epsilon=1.0, until_updates=None, rng=np.random.default_rng(0))
    noisy.new_episodes(np.arange(k), robot, can, learner_step=0)
    noisy.override(np.zeros(k, dtype=np.int64), robot)
    assert not noisy.expert.any()  # every action a random one: no demonstration
    none = Guide(k, episode_p=0.0, epsilon=0.0, until_updates=None, rng=np.random.default_rng(0))
    none.new_episodes(np.arange(k), robot, can, learner_step=0)
    none.override(np.zeros(k, dtype=np.int64), robot)
    assert not none.expert.any()


def test_an_n_step_transition_keeps_its_first_steps_mark() -> None:
    queue = NStepReturns(1, n=3, gamma=0.9)
    out = []
    for step, mark in enumerate([True, False, False, False]):
        one = _batch(1, demo=np.array([mark]), seed=step)
        one.episode_id[:] = 7
        one.episode_step[:] = step
        if (got := queue.push(one)) is not None:
            out.append(got)
    assert [bool(t.demo[0]) for t in out] == [True, False]  # type: ignore[index]


@pytest.mark.parametrize("kind", [KIND_EXPERIENCE, KIND_SAMPLE])
def test_the_wire_carries_demonstrations_and_a_message_without_them_has_none(kind: int) -> None:
    demo = np.array([True, False, True, False, False])
    batch = _batch(5, demo=demo)
    if kind == KIND_SAMPLE:  # with the prioritized replay's sample info before it
        batch.sample_index = np.arange(5, dtype=np.uint64)
        batch.sample_weight = np.full(5, 0.5, dtype=np.float32)
    data = encode(batch, kind=kind, sender="a", seq=1)
    assert len(data) == wire.message_bytes(
        5, sender="a", sample_info=kind == KIND_SAMPLE, demo=True
    )
    _, out = decode(data, expect_kind=kind)
    assert out.demo is not None and out.demo.dtype == np.bool_
    np.testing.assert_array_equal(out.demo, demo)
    _, plain = decode(encode(_batch(5, demo=None), kind=kind, sender="a", seq=1))
    assert plain.demo is None and not plain.demo_mask().any()
    bad = bytearray(data)
    bad[-1] = 2  # a demo value that is no flag
    with pytest.raises(WireError) as err:
        decode(bytes(bad))
    assert err.value.reason == "bad_flag"


def test_concat_and_select_keep_the_marks_of_mixed_batches() -> None:
    both = Transitions.concat([_batch(2, demo=np.array([True, False])), _batch(3, demo=None)])
    np.testing.assert_array_equal(both.demo, [True, False, False, False, False])  # type: ignore[arg-type]
    np.testing.assert_array_equal(both.select(slice(0, 1)).demo, [True])  # type: ignore[arg-type]
    assert Transitions.concat([_batch(2, demo=None)]).demo is None


def test_the_replay_stores_marks_and_its_snapshots_keep_them(tmp_path: Path) -> None:
    st = Storage(32)
    st.insert(_batch(4, demo=None))
    assert st.all().demo is None  # nothing demonstrated yet: samples carry no marks
    st.insert(_batch(3, demo=np.array([False, True, True]), seed=1))
    np.testing.assert_array_equal(st.all().demo, [False] * 5 + [True, True])  # type: ignore[arg-type]
    path, _ = write_snapshot(st, tmp_path)
    fresh = Storage(32)
    load_snapshot(path, fresh)
    np.testing.assert_array_equal(fresh.all().demo, st.all().demo)  # type: ignore[arg-type]
    # a snapshot from before demonstrations were stored: every transition unmarked
    meta = json.loads((path / "meta.json").read_text())
    del meta["lengths"]["demo"]
    (path / "meta.json").write_text(json.dumps(meta))
    (path / "demo.npy").unlink()
    old = Storage(32)
    load_snapshot(path, old)
    assert old.all().demo is None and old.size == st.size


def test_margin_loss_and_its_gradient_by_hand_and_by_autograd() -> None:
    q = torch.tensor([[1.0, 0.5, 0.0], [2.0, 0.0, 1.5], [0.0, 3.0, 0.0]], requires_grad=True)
    action = torch.tensor([0, 2, 1])
    demo = torch.tensor([True, True, False])
    loss, grad = margin_loss(q.detach(), action, demo, margin=0.8)
    # row 0: max(1.0, 0.5 + 0.8, 0.8) - 1.0 = 0.3; row 1: max(2.8, 0.8, 1.5) - 1.5 = 1.3;
    # row 2 is no demonstration
    assert float(loss) == pytest.approx((0.3 + 1.3) / 3)
    penalty = torch.full((3, 3), 0.8).scatter(1, action.view(-1, 1), 0.0)
    upper = (q + penalty).max(dim=1).values
    taken = q.gather(1, action.view(-1, 1)).squeeze(1)
    ((upper - taken) * demo.float()).sum().div(3).backward()
    torch.testing.assert_close(grad, q.grad)
    agreed, none = margin_loss(
        torch.tensor([[5.0, 0.0]]), torch.tensor([0]), torch.tensor([True]), margin=0.8
    )
    assert float(agreed) == 0.0 and not none.any()  # ahead by more than the margin: nothing


def test_dqn_update_with_the_margin_puts_the_demonstrated_action_ahead() -> None:
    torch.manual_seed(0)
    online = make_q_network("single", seed=0)
    target = copy.deepcopy(online)
    g = torch.Generator().manual_seed(0)
    b = 32
    scans = torch.rand(b, 3, 128, generator=g) * 3
    demo_action = torch.randint(0, 7, (b,), generator=g)

    def batch(demo: bool) -> Batch:
        everyone = torch.ones(b, 3, dtype=torch.bool)
        return Batch(
            scans=scans,
            present=everyone,
            action=demo_action,
            reward=torch.zeros(b),
            next_scans=scans,
            next_present=everyone,
            terminated=torch.ones(b, dtype=torch.bool),
            truncated=torch.zeros(b, dtype=torch.bool),
            demo=torch.full((b,), demo),
        )

    def gap(net: torch.nn.Module) -> float:
        with torch.no_grad():
            q = net(scans, torch.ones(b, 3, dtype=torch.bool))
        taken = q.gather(1, demo_action.view(-1, 1)).squeeze(1)
        others = q.scatter(1, demo_action.view(-1, 1), -1e9).max(dim=1).values
        return float((taken - others).mean())

    with_margin = copy.deepcopy(online)
    opt_plain, opt_margin = make_optimizer(online, lr=1e-3), make_optimizer(with_margin, lr=1e-3)
    cfg = DQNConfig(margin_weight=1.0, margin=0.8)
    for _ in range(40):
        plain = dqn_update(online, target, opt_plain, batch(True))
        margin = dqn_update(with_margin, target, opt_margin, batch(True), cfg)
    assert plain["margin_loss"] == 0.0 and plain["demo_share"] == 1.0
    assert margin["margin_loss"] > 0.0 or gap(with_margin) >= 0.8
    assert gap(with_margin) > gap(online) + 0.3
    off = dqn_update(with_margin, target, opt_margin, batch(False), cfg)
    assert off["margin_loss"] == 0.0 and off["demo_share"] == 0.0
    with pytest.raises(ValueError, match="margin"):
        DQNConfig(margin_weight=-1.0)
