"""One gradient path: dqn_update through pair_forward / pair_backward equals plain autograd.

For every network of Table I, one double-DQN step through the declared interface gives the
same loss, the same gradients and the same parameters after the step as the step written out
here with autograd over ``forward``. A subclass of the fused late-acc pass that overrides what
the pass computes (``features``, ``head``) trains its own network, never the old trunk.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator

import pytest
import torch
from torch import nn

from fusionrl.learner.bench import synthetic_batch
from fusionrl.learner.rules import (
    Batch,
    DQNConfig,
    double_dqn_target,
    dqn_update,
    make_optimizer,
    pseudo_huber,
)
from fusionrl.models import ARCHITECTURES, late_acc, make_q_network
from fusionrl.models.networks import LateAcc, QNetwork


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _batch(seed: int = 5, discount: bool = False) -> Batch:
    batch = synthetic_batch(16, torch.device("cpu"), seed=seed)
    batch.present[::3, 1] = False
    batch.next_present[::4, 2] = False
    if discount:
        g = torch.Generator().manual_seed(seed)
        batch.discount = 0.99 ** torch.randint(1, 4, (16,), generator=g).to(torch.float32)
    return batch


def _autograd_step(
    online: nn.Module, target: nn.Module, opt: torch.optim.Optimizer, batch: Batch, cfg: DQNConfig
) -> float:
    """The double-DQN step written out with autograd over the plain forward."""
    q = online(batch.scans, batch.present)
    with torch.no_grad():
        q_next = online(batch.next_scans, batch.next_present)
        q_target = target(batch.next_scans, batch.next_present)
        y = double_dqn_target(
            q_next, q_target, batch.reward, batch.terminated, cfg.gamma, discount=batch.discount
        )
    loss = pseudo_huber(y - q.gather(1, batch.action.view(-1, 1)).squeeze(1), cfg.huber_delta)
    loss = loss.mean()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return float(loss.detach())


def _same_step(a: nn.Module, b: nn.Module, batch: Batch, steps: int = 2) -> None:
    """dqn_update on ``a`` and the autograd step on ``b`` (same weights) agree, step by step."""
    b.load_state_dict(a.state_dict())
    target = copy.deepcopy(a)
    opt_a, opt_b = make_optimizer(a, lr=1e-3), make_optimizer(b, lr=1e-3)
    cfg = DQNConfig()
    for _ in range(steps):
        loss_a = dqn_update(a, target, opt_a, batch, cfg)["loss"]
        loss_b = _autograd_step(b, target, opt_b, batch, cfg)
        assert loss_a == pytest.approx(loss_b, rel=1e-5, abs=1e-7)
        for (name, pa), pb in zip(a.named_parameters(), b.parameters(), strict=True):
            assert pa.grad is not None and pb.grad is not None, name
            torch.testing.assert_close(pa.grad, pb.grad, rtol=1e-4, atol=1e-6, msg=name)
            torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6, msg=name)


@pytest.mark.parametrize("discount", [False, True], ids=["gamma", "discount"])
@pytest.mark.parametrize("name", ARCHITECTURES)
def test_dqn_update_equals_plain_autograd_step(name: str, discount: bool) -> None:
    _same_step(make_q_network(name, seed=3), make_q_network(name), _batch(discount=discount))


@pytest.mark.parametrize("name", ["late-acc", "acc-dp"])
def test_late_acc_takes_the_fused_pass(name: str) -> None:
    """So the test above holds the fused pass (not a fallback) to autograd."""
    net = make_q_network(name, seed=0)
    b = _batch()
    _, _, tape = net.pair_forward(b.scans, b.present, b.next_scans, b.next_present)
    assert isinstance(tape, late_acc.PairTape)


class DoubledFeatures(LateAcc):
    """A subclass whose trunk differs from late-acc's: the fused pass must not train it."""

    def features(self, scans: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return 2.0 * super().features(scans, present)


class ShiftedHead(LateAcc):
    def head(self, features: torch.Tensor) -> torch.Tensor:
        return super().head(features) + 1.0


@pytest.mark.parametrize("cls", [DoubledFeatures, ShiftedHead])
def test_a_subclass_that_changes_the_network_trains_its_own_network(
    cls: type[QNetwork],
) -> None:
    net = cls()
    b = _batch()
    q, q_next, tape = net.pair_forward(b.scans, b.present, b.next_scans, b.next_present)
    assert not isinstance(tape, late_acc.PairTape)  # the generic autograd path
    with torch.no_grad():
        torch.testing.assert_close(q, net(b.scans, b.present))
        torch.testing.assert_close(q_next, net(b.next_scans, b.next_present))
        plain = LateAcc()
        plain.load_state_dict(net.state_dict())
        assert not torch.allclose(q, plain(b.scans, b.present))  # the override matters
    _same_step(cls(), cls(), b)


def test_pair_backward_refuses_a_tape_of_another_pass() -> None:
    fused = make_q_network("late-acc", seed=0)
    b = _batch()
    _, _, tape = fused.pair_forward(b.scans, b.present, b.next_scans, b.next_present)
    with pytest.raises(TypeError, match="the tape comes from another pass"):
        make_q_network("single").pair_backward(tape, torch.zeros(16, 7))
