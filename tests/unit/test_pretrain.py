"""DQfD's pre-training (``learner.pretrain_updates``): scripted demonstrations from the actor's
own step, and updates on them that leave the run's schedules and step count where they were."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionrl.actors.demos import scripted_demonstrations
from fusionrl.arena import VectorArena
from fusionrl.core.config import ActorConfig, LearnerConfig, ReplayConfig
from fusionrl.learner.rules import Batch
from fusionrl.learner.step import Learner
from fusionrl.replay.table import Table


def _demos(n: int, *, privileged: bool = True, seed: int = 3) -> list:
    env = VectorArena(8, seed=seed)
    try:
        cfg = ActorConfig(n_step=3, guided_episode_p=0.0, guided_epsilon=0.1)
        return list(
            scripted_demonstrations(
                env, cfg, transitions=n, gamma=0.95, seed=seed, privileged=privileged
            )
        )
    finally:
        env.close()


def test_every_episode_is_driven_by_the_controller_and_carries_the_view() -> None:
    chunks = _demos(600)
    n = sum(len(c) for c in chunks)
    assert n >= 600
    demo = np.concatenate([c.demo for c in chunks])
    # guided_episode_p 0 in the settings, yet every episode is the controller's: its actions are
    # demonstrations but for the ~10% random ones (guided_epsilon)
    assert 0.8 < demo.mean() < 0.97
    can = np.concatenate([c.can_robot for c in chunks])
    assert np.isfinite(can).all()
    assert np.concatenate([c.bootstrap_steps for c in chunks]).max() == 3  # n-step returns
    rewards = np.concatenate([c.reward for c in chunks])
    assert np.isfinite(rewards).all() and rewards.std() > 0


def test_without_the_privileged_view_the_demonstrations_carry_none() -> None:
    assert all(c.can_robot is None for c in _demos(100, privileged=False))


def test_a_demonstration_count_below_one_is_refused() -> None:
    env = VectorArena(2, seed=0)
    try:
        with pytest.raises(ValueError, match="transitions"):
            next(
                scripted_demonstrations(
                    env, ActorConfig(), transitions=0, gamma=0.9, seed=0, privileged=False
                )
            )
    finally:
        env.close()


def test_pretraining_moves_the_network_toward_the_controller_but_not_the_run_step() -> None:
    chunks = _demos(2_000)
    table = Table(ReplayConfig(capacity=10_000, min_size_to_sample=100), seed=0)
    for c in chunks:
        table.store(c, sender="demo")
    cfg = LearnerConfig(
        architecture="late-acc",
        demo_margin_weight=1.0,
        aux_weight=10.0,
        lr=1e-3,
        lr_final=5e-5,
        total_updates=1_000,
        threads=1,
    )
    learner = Learner(cfg, seed=0)
    lr_before = learner.state.optimizer.param_groups[0]["lr"]
    probe = Batch.from_transitions(table.sample(512, wait_s=0.0), gamma=cfg.gamma)

    def agreement() -> float:
        with torch.no_grad():
            q = learner.state.online(probe.scans, probe.present)
        demo = probe.demo
        assert demo is not None
        return float((q.argmax(1) == probe.action)[demo].float().mean())

    before = agreement()
    margins = []
    for _ in range(150):
        got = table.sample(64, wait_s=0.0)
        m = learner.pretrain_step(Batch.from_transitions(got, gamma=cfg.gamma))
        margins.append(m["margin_loss"])
    assert learner.pretrain_steps == 150
    assert learner.learner_step == 0 and not learner.done  # the run's budget is untouched
    assert learner.state.optimizer.param_groups[0]["lr"] == lr_before  # no schedule moved
    assert np.mean(margins[-20:]) < np.mean(margins[:20])
    assert agreement() > before + 0.04  # (0.47 -> 0.54 when written)


# ---- the trunk fitted to the privileged bearing (learner.pretrain_bearing_updates) ----------
def test_privileged_states_are_random_starts_with_the_view() -> None:
    from fusionrl.learner.pretrain import privileged_states

    scans, present, can = privileged_states(5000, seed=1)
    assert scans.shape == (5000, 3, 128) and present.shape == (5000, 3) and can.shape == (5000, 2)
    assert present.all() and np.isfinite(can).all()
    assert len({tuple(r) for r in np.round(can, 4)}) == 5000  # 2 draws of 4,096, no repeat
    assert 0.4 < (can[:, 1] > 0).mean() < 0.6  # as often left as right
    again = privileged_states(5000, seed=1)
    np.testing.assert_array_equal(scans, again[0])


def test_bearing_pretraining_teaches_the_side_and_leaves_the_target_equal() -> None:
    from fusionrl.learner.pretrain import pretrain_bearing, privileged_states

    cfg = LearnerConfig(architecture="single", aux_weight=10.0, pretrain_bearing_updates=200)
    learner = Learner(cfg, seed=0)
    states = privileged_states(4096, seed=2)
    seen = []
    got = pretrain_bearing(
        learner,
        states,
        updates=1000,
        batch_size=64,
        lr=1e-3,
        progress=lambda step, m: seen.append((step, m["side_acc"])),
    )
    assert [s for s, _ in seen] == [500, 1000]
    # single's own lidar sees the can in about half of the random starts: it learns those
    assert got["side_acc"] > 0.7 and seen[-1][1] == got["side_acc"]
    assert learner.learner_step == 0
    for a, b in zip(
        learner.state.online.state_dict().values(),
        learner.state.target.state_dict().values(),
        strict=True,
    ):
        assert torch.equal(a, b)


def test_bearing_pretraining_needs_the_aux_head() -> None:
    with pytest.raises(ValueError, match="pretrain_bearing_updates needs aux_weight"):
        LearnerConfig(pretrain_bearing_updates=10)


def test_the_learner_process_refuses_the_probe_only_demonstration_pretraining() -> None:
    from fusionrl.learner.learner import check_supported

    check_supported(LearnerConfig())  # the defaults pass
    with pytest.raises(ValueError, match="learner.pretrain_updates=5"):
        check_supported(LearnerConfig(pretrain_updates=5))
