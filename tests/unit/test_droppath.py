"""DropPath never drops the robot's sensor and drops the others at rate p; ray dropout."""

from __future__ import annotations

import math

import pytest
import torch

from fusionrl.models import DropPath, RayDropout


def test_never_drops_sensor_0_and_rate_is_p() -> None:
    torch.manual_seed(0)
    dp = DropPath(p=0.5).train()
    n = 20_000
    out = dp(torch.ones(n, 3, dtype=torch.bool))
    assert out[:, 0].all()
    for col in (1, 2):
        kept = out[:, col].float().mean().item()
        # binomial(n, 0.5): 5 standard deviations is 0.018
        assert abs(kept - 0.5) < 5 * math.sqrt(0.25 / n)
    # independent draws: all four sensor subsets appear about equally (Sec. V-B)
    subsets = (out[:, 1].long() * 2 + out[:, 2].long()).bincount(minlength=4).float() / n
    assert torch.all((subsets - 0.25).abs() < 0.02)


@pytest.mark.parametrize("p", [0.0, 0.2, 1.0])
def test_rate_follows_p(p: float) -> None:
    torch.manual_seed(1)
    out = DropPath(p=p).train()(torch.ones(10_000, 3, dtype=torch.bool))
    assert out[:, 0].all()
    assert abs(1 - out[:, 1:].float().mean().item() - p) < 0.03


def test_absent_stays_absent_and_input_is_untouched() -> None:
    torch.manual_seed(2)
    present = torch.tensor([[True, False, True]] * 1000)
    before = present.clone()
    out = DropPath(p=0.5).train()(present)
    assert torch.equal(present, before)
    assert not out[:, 1].any()
    assert out[:, 0].all()


def test_per_batch_draws_one_pattern() -> None:
    torch.manual_seed(3)
    dp = DropPath(p=0.5, per_sample=False).train()
    patterns = set()
    for _ in range(200):
        out = dp(torch.ones(16, 3, dtype=torch.bool))
        assert (out == out[0]).all()  # one draw for the whole batch
        patterns.add(tuple(out[0].tolist()))
    assert patterns == {(True, a, b) for a in (False, True) for b in (False, True)}


def test_eval_mode_is_identity() -> None:
    present = torch.ones(8, 3, dtype=torch.bool)
    assert torch.equal(DropPath(0.9).eval()(present), present)
    scans = torch.rand(8, 3, 128)
    assert torch.equal(RayDropout(0.5).eval()(scans), scans)


def test_ray_dropout_rate_and_no_rescale() -> None:
    torch.manual_seed(4)
    scans = torch.full((200, 3, 128), 2.0)
    out = RayDropout(p=0.025).train()(scans)
    dropped = (out == 0).float().mean().item()
    assert abs(dropped - 0.025) < 0.004
    assert set(out.unique().tolist()) <= {0.0, 2.0}  # kept rays keep their distance


def test_bad_p_is_refused() -> None:
    with pytest.raises(ValueError, match="DropPath: p must lie in"):
        DropPath(p=1.5)
    with pytest.raises(ValueError, match="RayDropout: p must lie in"):
        RayDropout(p=-0.1)
    with pytest.raises(ValueError, match=r"present must be \(B, S\)"):
        DropPath().train()(torch.ones(3, dtype=torch.bool))
