"""`fusion probe --save-every`: the weights along the curve, one file per record."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from fusionrl.app.cli import app
from fusionrl.models import weights


def test_save_every_writes_the_weights_of_every_record(tmp_path: Path) -> None:
    out = tmp_path / "w" / "late.safetensors"
    args = ["probe", "--updates", "40", "--period-updates", "20", "--episodes", "1"]
    got = CliRunner().invoke(app, [*args, "--save", str(out), "--save-every"])
    assert got.exit_code == 0, got.output
    for step in (20, 40):
        snap = out.with_name(f"late.u{step}.safetensors")
        loaded = weights.load(snap)
        assert loaded.learner_step == step and loaded.architecture == "late-acc"
    assert weights.load(out).learner_step == 40


def test_save_every_without_save_is_refused_at_start() -> None:
    got = CliRunner().invoke(app, ["probe", "--updates", "1", "--save-every"])
    assert got.exit_code == 2 and "--save-every needs --save" in got.output
