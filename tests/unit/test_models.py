"""The seven networks of Table I: parameter counts, shapes, and missing-sensor behaviour."""

from __future__ import annotations

import pytest
import torch

from fusionrl.models import (
    ARCHITECTURES,
    PARAMETER_COUNTS,
    make_q_network,
    parameter_count,
    validate_architecture,
)

TABLE_I = {
    "single": 266_887,
    "early-small": 267_047,
    "early-large": 812_391,
    "late-concat": 796_551,
    "late-conv": 275_367,
    "late-acc": 272_263,
    "acc-dp": 272_263,
}


def _inputs(b: int = 5, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, 128, generator=g) * 5.6, torch.ones(b, 3, dtype=torch.bool)


def test_registry_names_match_config() -> None:
    from fusionrl.core.config import ARCHITECTURES as CONFIG_ARCHITECTURES

    assert ARCHITECTURES == tuple(TABLE_I) == CONFIG_ARCHITECTURES


@pytest.mark.parametrize("name", ARCHITECTURES)
def test_parameter_count_is_table_i(name: str) -> None:
    net = make_q_network(name)
    assert parameter_count(net) == TABLE_I[name] == PARAMETER_COUNTS[name]


@pytest.mark.parametrize("name", ARCHITECTURES)
def test_output_shape_and_dtype(name: str) -> None:
    scans, present = _inputs(4)
    q = make_q_network(name)(scans, present)
    assert q.shape == (4, 7) and q.dtype == torch.float32
    assert torch.isfinite(q).all()


def test_unknown_name_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="unknown architecture 'late-sum'.*late-acc"):
        make_q_network("late-sum")
    assert validate_architecture("late-acc") == "late-acc"


def test_seed_makes_init_repeatable() -> None:
    a = make_q_network("late-acc", seed=3).state_dict()
    b = make_q_network("late-acc", seed=3).state_dict()
    c = make_q_network("late-acc", seed=4).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["fc1.weight"], c["fc1.weight"])


def test_bad_input_shape_names_it() -> None:
    net = make_q_network("single")
    with pytest.raises(ValueError, match=r"scans must be \(B, 3, 128\), got \(2, 128\)"):
        net(torch.zeros(2, 128), torch.ones(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="present must be"):
        net(torch.zeros(2, 3, 128), torch.ones(2, 2, dtype=torch.bool))


@pytest.mark.parametrize(
    "name", ["single", "early-small", "early-large", "late-concat", "late-conv"]
)
def test_absent_sensor_reads_as_zeros(name: str) -> None:
    """Every model but the accumulating ones sees a missing sensor's scan as zeros."""
    net = make_q_network(name, seed=1)
    scans, present = _inputs(6)
    present[:, 2] = False
    present[::2, 1] = False
    zeroed = scans * present.unsqueeze(-1)
    torch.testing.assert_close(net(scans, present), net(zeroed, torch.ones_like(present)))


@pytest.mark.parametrize("name", ["late-acc", "acc-dp"])
def test_absent_sensor_path_left_out_of_the_sum(name: str) -> None:
    """late-acc / acc-dp: an absent path contributes nothing (not even its conv biases)."""
    net = make_q_network(name, seed=2)
    scans, present = _inputs(6)
    present[:, 1] = False
    q = net(scans, present)
    # whatever the absent sensor's scan holds, the output is the same
    other = scans.clone()
    other[:, 1] = torch.rand(6, 128) * 5
    torch.testing.assert_close(net(other, present), q)
    # and it differs from feeding zeros through the path (its biases would add in)
    zero_scan = scans.clone()
    zero_scan[:, 1] = 0
    assert not torch.allclose(net(zero_scan, torch.ones_like(present)), q)
    # by hand: the sum of the two present paths' pre-activations, then ReLU and the head
    maps = net.paths(scans)  # (B, 96, 1, 32): sensor s owns channels [32s, 32s+32)
    summed = torch.relu(maps[:, 0:32] + maps[:, 64:96])  # (B, 32, 1, 32)
    manual = net.head(summed.permute(0, 2, 3, 1).reshape(6, 1024))  # position-major l*32 + o
    torch.testing.assert_close(q, manual)


@pytest.mark.parametrize("name", ARCHITECTURES)
def test_pair_path_equals_two_forwards_and_their_gradient(name: str) -> None:
    """pair_forward / pair_backward (fused for late-acc / acc-dp) give net(s), net(s') and
    autograd's gradient of net(s), accumulated into .grad as backward() does."""
    net = make_q_network(name, seed=4).double()
    ref = make_q_network(name, seed=4).double()
    scans, present = _inputs(5)
    next_scans, next_present = _inputs(5, seed=1)
    present[1, 2] = next_present[3, 1] = False
    scans, next_scans = scans.double(), next_scans.double()
    q, q_next, tape = net.pair_forward(scans, present, next_scans, next_present)
    assert not q_next.requires_grad and not q.requires_grad
    weights = torch.randn(5, 7, dtype=torch.float64)
    net.pair_backward(tape, weights)
    q_ref = ref(scans, present)
    (q_ref * weights).sum().backward()
    torch.testing.assert_close(q, q_ref.detach())
    with torch.no_grad():
        torch.testing.assert_close(q_next, ref(next_scans, next_present))
    for (pname, p), p_ref in zip(net.named_parameters(), ref.parameters(), strict=True):
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), pname
        torch.testing.assert_close(p.grad, p_ref.grad, msg=pname)


def test_pair_forward_checks_its_inputs() -> None:
    net = make_q_network("late-acc")
    scans, present = _inputs(4)
    with pytest.raises(ValueError, match="s and s' batches differ"):
        net.pair_forward(scans, present, scans[:3], present[:3])
    with pytest.raises(ValueError, match=r"late-acc: scans must be \(B, 3, 128\)"):
        net.pair_forward(scans, present, scans[:, :2], present)


def test_single_ignores_remote_sensors() -> None:
    net = make_q_network("single", seed=0)
    scans, present = _inputs(3)
    other = scans.clone()
    other[:, 1:] = 0
    torch.testing.assert_close(net(scans, present), net(other, present))


def test_late_paths_are_separate_per_sensor() -> None:
    """The grouped convolution keeps sensor s's conv stack to its own scan."""
    net = make_q_network("late-concat", seed=0)
    scans, _ = _inputs(2)
    maps = net.paths(scans)
    changed = scans.clone()
    changed[:, 2] += 1.0
    maps2 = net.paths(changed)
    torch.testing.assert_close(maps[:, :64], maps2[:, :64])
    assert not torch.allclose(maps[:, 64:], maps2[:, 64:])


def test_feature_map_is_32_long() -> None:
    net = make_q_network("late-acc")
    assert net.paths(torch.zeros(1, 3, 128)).shape == (1, 96, 1, 32)
