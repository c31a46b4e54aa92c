"""`fusion robot table` when one cell's run fails: one line naming the policy, the condition
and where its processes' output is, exit status 1, no traceback (the failing run itself, a
plant that exits non-zero, is exercised end to end by hand: it takes a minute for the plant to
give up on a policy node that never starts)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fusionrl.app.cli import app


def test_a_failed_cell_is_one_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import fusionrl.robot.table as table

    weights = tmp_path / "acc-dp.safetensors"
    weights.write_bytes(b"x")

    def failing(**_: Any) -> Path:
        raise RuntimeError("acc-dp under none: the plant exited with 1 (its processes' output: L)")

    monkeypatch.setattr(table, "run_table", failing)
    res = CliRunner().invoke(
        app,
        ["robot", "table", "--weights", str(weights), "--out-dir", str(tmp_path / "out")],
    )
    assert res.exit_code == 1, res.output
    assert "error: acc-dp under none: the plant exited with 1" in res.output
    assert "Traceback" not in res.output
    assert not isinstance(res.exception, RuntimeError)  # turned into the exit, not raised
