"""Learner checkpoints: exact round trip, resuming equals not stopping, atomic and pruned."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from fusionrl.learner.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_latest,
    restore,
    save_checkpoint,
)


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """Tiny nets: OpenMP threads only contend on a busy 2-core machine (seconds, not ms)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _nets(seed: int = 0) -> tuple[torch.nn.Module, torch.nn.Module, torch.optim.Optimizer]:
    torch.manual_seed(seed)
    online = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    target = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    target.load_state_dict(online.state_dict())
    return online, target, torch.optim.RMSprop(online.parameters(), lr=1e-3)


def _train(online: torch.nn.Module, optimizer: torch.optim.Optimizer, steps: int) -> None:
    for _ in range(steps):
        x = torch.randn(16, 4)  # draws from the global generator: checks the RNG is restored
        loss = online(x).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def _params(net: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def test_resume_is_identical_to_not_stopping(tmp_path: Path) -> None:
    online, target, opt = _nets()
    _train(online, opt, 5)
    path = save_checkpoint(
        tmp_path,
        learner_step=5,
        architecture="toy",
        online=online,
        target=target,
        optimizer=opt,
        counters={"weights_version": 2},
    )
    _train(online, opt, 5)
    expected = _params(online)

    online2, target2, opt2 = _nets(seed=123)  # different init: everything must come from disk
    ckpt = load_checkpoint(path)
    assert ckpt.learner_step == 5 and ckpt.counters == {"weights_version": 2}
    restore(ckpt, online=online2, target=target2, optimizer=opt2, architecture="toy")
    for a, b in zip(_params(target2), _params(target), strict=True):
        torch.testing.assert_close(a, b)
    _train(online2, opt2, 5)
    for a, b in zip(_params(online2), expected, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_files_are_safetensors_and_json_only(tmp_path: Path) -> None:
    online, target, opt = _nets()
    _train(online, opt, 1)
    path = save_checkpoint(
        tmp_path, learner_step=1, architecture="toy", online=online, target=target, optimizer=opt
    )
    assert sorted(p.name for p in path.iterdir()) == ["meta.json", "tensors.safetensors"]
    meta = json.loads((path / "meta.json").read_text())
    assert meta["learner_step"] == 1 and meta["optimizer"]["param_groups"][0]["lr"] == 1e-3


def test_keep_prunes_and_latest_skips_incomplete(tmp_path: Path) -> None:
    online, target, opt = _nets()
    for step in (10, 20, 30, 40):
        save_checkpoint(
            tmp_path,
            learner_step=step,
            architecture="toy",
            online=online,
            target=target,
            optimizer=opt,
            keep=2,
        )
    assert [p.name for p in list_checkpoints(tmp_path)] == [
        "ckpt-000000000030",
        "ckpt-000000000040",
    ]
    # A learner killed mid-write leaves a temporary folder and a folder without meta.json.
    (tmp_path / ".ckpt-000000000050.tmp-99").mkdir()
    (tmp_path / "ckpt-000000000060").mkdir()
    assert latest_checkpoint(tmp_path).name == "ckpt-000000000040"
    # A corrupt newest checkpoint falls back to the one before.
    (tmp_path / "ckpt-000000000040" / "tensors.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(tmp_path / "ckpt-000000000040")
    assert load_latest(tmp_path).learner_step == 30
    assert load_latest(tmp_path / "nowhere") is None


def test_same_step_twice_and_architecture_mismatch(tmp_path: Path) -> None:
    online, target, opt = _nets()
    for _ in range(2):
        path = save_checkpoint(
            tmp_path,
            learner_step=7,
            architecture="toy",
            online=online,
            target=target,
            optimizer=opt,
        )
    ckpt = load_checkpoint(path)
    with pytest.raises(CheckpointError, match="architecture 'toy'"):
        restore(ckpt, online=online, target=target, optimizer=opt, architecture="late-acc")
    small = torch.nn.Linear(4, 2)
    with pytest.raises(CheckpointError, match="does not fit"):
        restore(ckpt, online=small, target=small, optimizer=torch.optim.RMSprop(small.parameters()))
    with pytest.raises(ValueError, match="keep"):
        save_checkpoint(
            tmp_path,
            learner_step=8,
            architecture="toy",
            online=online,
            target=target,
            optimizer=opt,
            keep=0,
        )


def _late_acc_run(tmp_path: Path) -> tuple[Path, list[torch.nn.Module], torch.optim.Optimizer]:
    from fusionrl.learner.bench import synthetic_batch
    from fusionrl.learner.rules import dqn_update, make_optimizer
    from fusionrl.models import make_q_network

    online = make_q_network("late-acc", seed=0)
    target = make_q_network("late-acc", seed=1)
    opt = make_optimizer(online)
    for _ in range(3):
        dqn_update(online, target, opt, synthetic_batch(8, torch.device("cpu")))
    path = save_checkpoint(
        tmp_path,
        learner_step=3,
        architecture="late-acc",
        online=online,
        target=target,
        optimizer=opt,
        counters={},
    )
    return path, [online, target], opt


def test_optimizer_state_is_stored_per_parameter(tmp_path: Path) -> None:
    from safetensors.torch import load_file

    path, (online, _), _ = _late_acc_run(tmp_path)
    tensors = load_file(str(path / "tensors.safetensors"))
    meta = json.loads((path / "meta.json").read_text())
    assert meta["format"] == 3
    for i, (name, p) in enumerate(online.named_parameters()):
        assert tensors[f"optimizer/{i}/square_avg"].shape == p.shape, name


def test_format_2_flat_optimizer_state_is_upgraded(tmp_path: Path) -> None:
    """Format 2 held the former FlatRMSprop's state: one flat mean square for the network."""
    from safetensors.torch import load_file, save_file

    from fusionrl.learner.rules import make_optimizer
    from fusionrl.models import make_q_network

    path, (online, target), opt = _late_acc_run(tmp_path)
    tensors = load_file(str(path / "tensors.safetensors"))
    n = len(list(online.parameters()))
    squares = [tensors.pop(f"optimizer/{i}/square_avg").reshape(-1) for i in range(n)]
    steps = [tensors.pop(f"optimizer/{i}/step") for i in range(n)]
    tensors["optimizer/0/square_avg"] = torch.cat(squares)
    tensors["optimizer/0/step"] = steps[0]
    save_file(tensors, str(path / "tensors.safetensors"))
    meta = json.loads((path / "meta.json").read_text())
    meta["format"] = 2
    lr = meta["optimizer"]["param_groups"][0]["lr"]
    meta["optimizer"]["param_groups"] = [
        {
            "lr": lr,
            "alpha": 0.9,
            "eps": 1e-5,
            "weight_decay": 0,
            "momentum": 0,
            "centered": False,
            "capturable": False,
            "foreach": False,
            "maximize": False,
            "differentiable": False,
            "params": [0],
        }
    ]
    (path / "meta.json").write_text(json.dumps(meta))

    online2 = make_q_network("late-acc", seed=5)
    target2 = make_q_network("late-acc", seed=6)
    opt2 = make_optimizer(online2)
    restore(load_checkpoint(path), online=online2, target=target2, optimizer=opt2)
    for a, b in zip(online2.state_dict().values(), online.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(target2.state_dict().values(), target.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for pa, pb in zip(online.parameters(), online2.parameters(), strict=True):
        assert torch.equal(opt.state[pa]["square_avg"], opt2.state[pb]["square_avg"])
        assert int(opt2.state[pb]["step"]) == 3


def test_format_1_checkpoint_is_refused_naming_the_format(tmp_path: Path) -> None:
    path, _, _ = _late_acc_run(tmp_path)
    meta = json.loads((path / "meta.json").read_text())
    meta["format"] = 1
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="has format 1"):
        load_checkpoint(path)
