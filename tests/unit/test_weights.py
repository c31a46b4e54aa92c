"""Weights as safetensors with metadata: round trips and clear refusals."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
import torch

from fusionrl.models import ARCHITECTURES, make_q_network
from fusionrl.models.weights import (
    WeightsError,
    build,
    from_bytes,
    load,
    save,
    to_bytes,
)


@pytest.mark.parametrize("name", ARCHITECTURES)
def test_round_trip_every_architecture(name: str) -> None:
    net = make_q_network(name, seed=5)
    data = to_bytes(net, architecture=name, version=7, learner_step=12_345)
    loaded = from_bytes(data, expect_architecture=name)
    assert (loaded.architecture, loaded.version, loaded.learner_step) == (name, 7, 12_345)
    assert loaded.metadata["format_version"] == "2"
    rebuilt = build(loaded)
    assert not rebuilt.training
    x, p = torch.rand(3, 3, 128) * 5, torch.tensor([[True, True, False]] * 3)
    torch.testing.assert_close(rebuilt(x, p), net.eval()(x, p), rtol=0, atol=0)


def test_not_a_pickle() -> None:
    data = to_bytes(make_q_network("single"), architecture="single", version=0, learner_step=0)
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    assert header["__metadata__"]["architecture"] == "single"
    assert header["__metadata__"]["parameter_count"] == "266887"
    assert b"\x80\x04" not in data[:2]


def test_architecture_mismatch_names_both() -> None:
    data = to_bytes(make_q_network("late-acc"), architecture="late-acc", version=1, learner_step=2)
    with pytest.raises(WeightsError, match="expected 'late-concat', found 'late-acc'"):
        from_bytes(data, expect_architecture="late-concat")


def test_metadata_must_match_network() -> None:
    with pytest.raises(WeightsError, match="network is 'single' but metadata would say 'late-acc'"):
        to_bytes(make_q_network("single"), architecture="late-acc", version=0, learner_step=0)


@pytest.mark.parametrize(
    "data, message",
    [
        (b"", "shorter than a header"),
        (b"\xff" * 16, "header length"),
        (struct.pack("<Q", 4) + b"nope", "header is not JSON"),
        (struct.pack("<Q", 2) + b"{}", "not fusionrl weights"),
    ],
)
def test_corrupt_bytes_are_refused(data: bytes, message: str) -> None:
    with pytest.raises(WeightsError, match=message):
        from_bytes(data)


def test_truncated_file_is_refused() -> None:
    data = to_bytes(make_q_network("single"), architecture="single", version=0, learner_step=0)
    with pytest.raises(WeightsError, match="corrupt weights"):
        from_bytes(data[: len(data) // 2])


def test_foreign_tensors_are_refused() -> None:
    # late-acc tensors under an early-large label: shapes do not fit
    from safetensors.torch import save as st_save

    tensors = {k: v.contiguous() for k, v in make_q_network("late-acc").state_dict().items()}
    meta = {
        "format": "fusionrl-weights",
        "format_version": "1",
        "architecture": "early-large",
        "version": "0",
        "learner_step": "0",
    }
    expected = r"weights of 'early-large': fc1.weight expected float32 \(256, 3072\)"
    with pytest.raises(WeightsError, match=expected):
        from_bytes(st_save(tensors, metadata=meta))
    del tensors["fc2.bias"]
    meta["architecture"] = "late-acc"
    with pytest.raises(WeightsError, match=r"missing tensors \['fc2.bias'\]"):
        from_bytes(st_save(tensors, metadata=meta))


def test_bad_metadata_is_refused() -> None:
    from safetensors.torch import save as st_save

    tensors = {k: v.contiguous() for k, v in make_q_network("single").state_dict().items()}
    meta = {
        "format": "fusionrl-weights",
        "format_version": "3",
        "architecture": "single",
        "version": "0",
        "learner_step": "0",
    }
    with pytest.raises(WeightsError, match=r"format_version: expected one of \(1, 2\), found 3"):
        from_bytes(st_save(tensors, metadata=meta))
    meta.update(format_version="1", architecture="double")
    with pytest.raises(WeightsError, match="found 'double'"):
        from_bytes(st_save(tensors, metadata=meta))
    meta.update(architecture="single", version="-1")
    with pytest.raises(WeightsError, match="version must be >= 0"):
        from_bytes(st_save(tensors, metadata=meta))


def test_save_is_atomic_and_load_names_the_file(tmp_path: Path) -> None:
    net = make_q_network("late-conv", seed=0)
    path = save(
        tmp_path / "w" / "late.safetensors",
        net,
        architecture="late-conv",
        version=3,
        learner_step=9,
    )
    assert path.exists() and [p.name for p in path.parent.iterdir()] == ["late.safetensors"]
    assert load(path, expect_architecture="late-conv").version == 3
    with pytest.raises(WeightsError, match="cannot read weights file"):
        load(tmp_path / "missing.safetensors")
    path.write_bytes(b"garbage!garbage!")
    with pytest.raises(WeightsError, match=str(path)):
        load(path)


@pytest.mark.parametrize("name", ["late-acc", "acc-dp"])
def test_format_1_late_acc_loads_into_todays_layout(name: str) -> None:
    """A format 1 file (fc1 columns channel-major, o*32 + l) computes what it computed then."""
    import torch.nn.functional as F
    from safetensors.torch import save as st_save

    torch.manual_seed(0)
    old = {k: torch.randn_like(v) * 0.1 for k, v in make_q_network(name).state_dict().items()}
    meta = {
        "format": "fusionrl-weights",
        "format_version": "1",
        "architecture": name,
        "version": "3",
        "learner_step": "10",
    }
    loaded = from_bytes(st_save(old, metadata=meta), expect_architecture=name)
    net = build(loaded)
    scans = torch.rand(4, 3, 128) * 5
    present = torch.tensor([[True, True, True], [True, False, True], [True, True, False]] * 2)[:4]
    # the format 1 network, written out: per-sensor paths, sensor-major maps, masked sum
    h = F.relu(
        F.conv1d(scans, old["conv1.weight"], old["conv1.bias"], stride=2, padding=2, groups=3)
    )
    maps = F.conv1d(h, old["conv2.weight"], old["conv2.bias"], stride=2, padding=2, groups=3)
    summed = (maps.reshape(4, 3, 1024) * present.float().unsqueeze(-1)).sum(dim=1)
    z = F.relu(F.linear(F.relu(summed), old["fc1.weight"], old["fc1.bias"]))
    expected = F.linear(z, old["fc2.weight"], old["fc2.bias"])
    with torch.no_grad():
        torch.testing.assert_close(net(scans, present), expected)
    assert not torch.equal(loaded.state_dict["fc1.weight"], old["fc1.weight"])


def test_format_1_other_architectures_load_unchanged() -> None:
    from safetensors.torch import save as st_save

    state = {k: v.contiguous() for k, v in make_q_network("late-conv", seed=1).state_dict().items()}
    meta = {
        "format": "fusionrl-weights",
        "format_version": "1",
        "architecture": "late-conv",
        "version": "0",
        "learner_step": "0",
    }
    loaded = from_bytes(st_save(state, metadata=meta))
    for key, value in state.items():
        assert torch.equal(loaded.state_dict[key], value), key
