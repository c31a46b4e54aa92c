"""fusionrl.learner.optimizer: RMSProp (Sec. V-A) as fused Adam on public torch APIs.

Its steps equal RMSprop written out in plain torch, its state dict is torch's RMSprop one with
one entry per network parameter, it resumes bit for bit through a checkpoint, and it reads the
former FlatRMSprop's flat state.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from torch import nn

from fusionrl.learner.bench import synthetic_batch
from fusionrl.learner.checkpoint import load_checkpoint, restore, save_checkpoint
from fusionrl.learner.optimizer import RMSPROP_ALPHA, RMSPROP_EPS, FusedRMSprop, make_optimizer
from fusionrl.learner.rules import dqn_update
from fusionrl.models import make_q_network

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class ReferenceRMSprop:
    """p -= lr g / (sqrt(v) + eps), v = alpha v + (1 - alpha) g^2, v from 0: torch's RMSprop."""

    def __init__(self, params: list[nn.Parameter], lr: float, alpha: float, eps: float) -> None:
        self.params, self.lr, self.alpha, self.eps = params, lr, alpha, eps
        self.v = [torch.zeros_like(p) for p in params]

    @torch.no_grad()
    def step(self) -> None:
        for p, v in zip(self.params, self.v, strict=True):
            if p.grad is None:
                continue
            g = p.grad
            v.copy_(self.alpha * v + (1.0 - self.alpha) * g * g)
            p.copy_(p - self.lr * g / (torch.sqrt(v) + self.eps))


def _inputs(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(8, 3, 128, generator=g) * 5, torch.ones(8, 3, dtype=torch.bool)


def _loss_step(net: nn.Module, x: torch.Tensor, p: torch.Tensor) -> None:
    for param in net.parameters():
        param.grad = None
    net(x, p).square().mean().backward()


def _close(a: nn.Module, b: nn.Module) -> None:
    for (name, pa), pb in zip(a.named_parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-7, msg=name)


@pytest.mark.parametrize(("name", "steps"), [("late-acc", 70), ("single", 20)])
def test_steps_equal_reference_rmsprop(name: str, steps: int) -> None:
    """Several steps (late-acc: through the mean square floor at step 64), one without
    gradients. (Far past 20 steps this small problem turns chaotic: the loss is ~1e-5, the
    RMSprop steps stay ~lr, and float rounding flips ReLUs; torch's RMSprop drifts too.)"""
    a = make_q_network(name, seed=0)
    b = copy.deepcopy(a)
    opt = make_optimizer(a, lr=1e-3)
    ref = ReferenceRMSprop(list(b.parameters()), 1e-3, RMSPROP_ALPHA, RMSPROP_EPS)
    x, p = _inputs()
    for i in range(steps):
        for net, o in ((a, opt), (b, ref)):
            if i == 5:
                net.zero_grad(set_to_none=True)  # no gradient: the step changes nothing
            else:
                _loss_step(net, x, p)
            o.step()
    _close(a, b)
    for (name_, pa), v in zip(a.named_parameters(), ref.v, strict=True):
        sq = opt.state[pa]["square_avg"]
        torch.testing.assert_close(sq, v, rtol=1e-5, atol=1e-12, msg=name_)
        assert int(opt.state[pa]["step"]) == steps - 1


def test_equals_torch_rmsprop() -> None:
    a = make_q_network("late-acc", seed=1)
    b = copy.deepcopy(a)
    opt_a = make_optimizer(a, lr=1e-3)
    opt_b = torch.optim.RMSprop(b.parameters(), lr=1e-3, alpha=RMSPROP_ALPHA, eps=RMSPROP_EPS)
    x, p = _inputs(1)
    for _ in range(5):
        for net, opt in ((a, opt_a), (b, opt_b)):
            _loss_step(net, x, p)
            opt.step()
    _close(a, b)


def test_state_dict_has_one_entry_per_parameter() -> None:
    net = make_q_network("late-acc", seed=0)
    opt = make_optimizer(net, lr=2e-4)
    x, p = _inputs()
    _loss_step(net, x, p)
    opt.step()
    state = opt.state_dict()
    params = list(net.parameters())
    assert sorted(state["state"]) == list(range(len(params))) == state["param_groups"][0]["params"]
    for i, param in enumerate(params):
        entry = state["state"][i]
        assert set(entry) == {"step", "square_avg"}  # torch.optim.RMSprop's
        assert entry["square_avg"].shape == param.shape and int(entry["step"]) == 1
    group = state["param_groups"][0]  # RMSprop's constants, not the per-step lr / eps
    assert group["lr"] == 2e-4 and group["eps"] == RMSPROP_EPS
    assert group["alpha"] == RMSPROP_ALPHA and not group["momentum"] and not group["centered"]
    # the same layout as torch's RMSprop: it loads there and back
    plain = torch.optim.RMSprop(net.parameters())
    plain.load_state_dict(state)
    make_optimizer(make_q_network("late-acc")).load_state_dict(plain.state_dict())


def test_checkpoint_round_trip_resumes_bit_for_bit(tmp_path: Path) -> None:
    """Saved mid-run and restored through fusionrl/learner/checkpoint.py: the same steps, bit for
    bit, before the next mean square floor and through it (step 128)."""
    batch = synthetic_batch(8, torch.device("cpu"), seed=2)
    target = make_q_network("late-acc", seed=1)

    def run(net: nn.Module, opt: torch.optim.Optimizer, steps: int) -> None:
        for _ in range(steps):
            dqn_update(net, target, opt, batch)

    def same(a: nn.Module, oa: FusedRMSprop, b: nn.Module, ob: FusedRMSprop) -> None:
        for (name, pa), pb in zip(a.named_parameters(), b.parameters(), strict=True):
            assert torch.equal(pa, pb), name
            for key in ("step", "square_avg"):
                assert torch.equal(oa.state[pa][key], ob.state[pb][key]), (name, key)

    net = make_q_network("late-acc", seed=0)
    opt = make_optimizer(net)
    run(net, opt, 70)  # past one floor (step 64), stopping between two
    path = save_checkpoint(
        tmp_path,
        learner_step=70,
        architecture="late-acc",
        online=net,
        target=target,
        optimizer=opt,
    )
    resumed = make_q_network("late-acc", seed=7)
    resumed_opt = make_optimizer(resumed)
    restore(
        load_checkpoint(path),
        online=resumed,
        target=make_q_network("late-acc"),
        optimizer=resumed_opt,
    )
    same(net, opt, resumed, resumed_opt)
    run(net, opt, 10)
    run(resumed, resumed_opt, 10)
    same(net, opt, resumed, resumed_opt)
    run(net, opt, 50)
    run(resumed, resumed_opt, 50)
    same(net, opt, resumed, resumed_opt)


def test_mean_square_stays_normal() -> None:
    """Entries whose gradient stays 0 decay by alpha a step; the floor keeps them normal."""
    net = make_q_network("single", seed=0)
    opt = make_optimizer(net)
    tiny = torch.finfo(torch.float32).tiny
    params = list(net.parameters())
    for step in range(300):
        for p in params:
            p.grad = torch.zeros_like(p)
            if step == 0:
                p.grad.view(-1)[::2] = 0.01  # half the entries get one gradient, then never
        opt.step()
        for p in params:
            sq = opt.state[p]["square_avg"]
            assert bool((sq >= tiny).all()), f"subnormal or zero mean square after step {step}"
    # a loaded state of zeros (torch's RMSprop starts there) is floored within 64 steps
    state = opt.state_dict()
    for entry in state["state"].values():
        entry["square_avg"] = torch.zeros_like(entry["square_avg"])
    opt.load_state_dict(state)
    for _ in range(64):
        opt.step()
    assert all(bool((opt.state[p]["square_avg"] >= tiny).all()) for p in params)


def test_some_parameters_without_gradient_take_the_same_rmsprop_steps() -> None:
    a = make_q_network("single", seed=0)
    b = copy.deepcopy(a)
    opt = make_optimizer(a, lr=1e-3)
    ref = ReferenceRMSprop(list(b.parameters()), 1e-3, RMSPROP_ALPHA, RMSPROP_EPS)
    x, p = _inputs()
    for i in range(4):
        for net, o in ((a, opt), (b, ref)):
            _loss_step(net, x, p)
            if i == 1:
                next(net.parameters()).grad = None  # the first parameter skips a step
            o.step()
    _close(a, b)
    first = next(a.parameters())
    assert int(opt.state[first]["step"]) == 3 and int(opt.state[a.fc2.bias]["step"]) == 4


def test_parameters_moved_after_make_optimizer_still_train() -> None:
    a = make_q_network("single", seed=0)
    b = copy.deepcopy(a)
    opt = make_optimizer(a, lr=1e-3)
    for param in a.parameters():
        param.data = param.data.clone()  # what net.to(another device) does
    ref = ReferenceRMSprop(list(b.parameters()), 1e-3, RMSPROP_ALPHA, RMSPROP_EPS)
    x, p = _inputs()
    for _ in range(3):
        for net, o in ((a, opt), (b, ref)):
            _loss_step(net, x, p)
            o.step()
    _close(a, b)


@pytest.mark.parametrize("flat", [False, True], ids=["torch-rmsprop", "flat-rmsprop"])
def test_loads_rmsprop_states(flat: bool) -> None:
    """torch's RMSprop state dict, or the former FlatRMSprop's (checkpoint format 2: one
    parameter holding the whole network's mean square), continues as RMSprop would."""
    a = make_q_network("late-acc", seed=0)
    b = copy.deepcopy(a)
    opt_b = torch.optim.RMSprop(b.parameters(), lr=1e-3, alpha=RMSPROP_ALPHA, eps=RMSPROP_EPS)
    x, p = _inputs()
    for _ in range(3):
        _loss_step(b, x, p)
        opt_b.step()
    a.load_state_dict(b.state_dict())
    state = copy.deepcopy(opt_b.state_dict())
    if flat:
        squares = [state["state"][i]["square_avg"].reshape(-1) for i in sorted(state["state"])]
        state["state"] = {0: {"step": state["state"][0]["step"], "square_avg": torch.cat(squares)}}
        state["param_groups"][0]["params"] = [0]
    opt_a = make_optimizer(a, lr=5e-2)
    opt_a.load_state_dict(state)
    assert opt_a.param_groups[0]["lr"] == 1e-3
    for _ in range(3):
        for net, opt in ((a, opt_a), (b, opt_b)):
            _loss_step(net, x, p)
            opt.step()
    _close(a, b)
    assert int(opt_a.state[a.fc1.weight]["step"]) == 6


def test_no_private_torch_api_in_learner_or_models() -> None:
    private = re.compile(r"\btorch\._[a-z]")
    for folder in ("learner", "models"):
        for path in sorted((ROOT / folder).glob("*.py")):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                assert not private.search(line), f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
