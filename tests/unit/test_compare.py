"""fusion compare (fusionrl/app/report/compare.py): two recipes of one model on the same starts,
each figure's paired difference with its interval and a verdict only a clear interval decides."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fusionrl.app.report.compare import compare, comparison_table
from fusionrl.evaluation import EvalError, EvalResult


def _record(rng: np.random.Generator, grip_p: float, n: int = 60, digest: str = "d") -> EvalResult:
    grips = rng.random(n) < grip_p
    return EvalResult(
        returns=np.where(grips, -3.0, -20.0) + rng.normal(0, 1, n),
        successes=grips,
        final_distances=np.where(grips, 0.03, 0.4),
        lengths=np.full(n, 100),
        meta={"configs_sha256": digest, "episodes": n},
        revisits=np.zeros(n, dtype=np.int64),
        collisions=np.where(grips, 0, 6),
        loops=~grips,
        collision_loops=np.zeros(n, dtype=bool),
    )


def _seeds(
    grip_p: float, seeds: range, offset: int = 0, **kw: object
) -> dict[int | None, EvalResult]:
    return {s: _record(np.random.default_rng(100 * offset + s), grip_p, **kw) for s in seeds}  # type: ignore[arg-type]


def test_a_clearly_better_recipe_is_better_on_every_figure_and_the_same_is_undecided() -> None:
    base, better = _seeds(0.3, range(3)), _seeds(0.9, range(3), offset=1)
    c = compare(base, better, model="late-acc", n_boot=500)
    rows = {r.figure: r for r in c.rows}
    assert set(rows) == {
        "success_rate",
        "within_10cm",
        "median_return",
        "iqm_return",
        "loop_rate",
        "mean_collisions",
    }
    assert all(r.outcome == "better" for r in rows.values()), rows
    g = rows["success_rate"]
    assert g.difference.point == pytest.approx(g.against.point - g.base.point)
    assert 0.45 < g.difference.point < 0.75 and g.difference.lo > 0
    # fewer loops and collisions are better: their differences are below zero
    assert rows["loop_rate"].difference.hi < 0 and rows["mean_collisions"].difference.hi < 0
    worse = compare(better, base, model="late-acc", n_boot=500)
    assert all(r.outcome == "worse" for r in worse.rows)
    same = compare(base, base, model="late-acc", n_boot=500)
    for r in same.rows:  # the same records paired with themselves: exactly no difference
        assert r.difference.point == 0.0 and r.outcome == "undecided"
    table = comparison_table(c, "today", "margin")
    assert "| grips |" in table and "better" in table and "seeds 0, 1, 2" in table


def test_records_on_other_starts_or_without_loops_are_refused_or_left_out() -> None:
    with pytest.raises(EvalError, match="different starts"):
        compare(_seeds(0.5, range(2)), _seeds(0.5, range(2), digest="other"), model="m")
    old = _seeds(0.5, range(2))
    for r in old.values():  # written before the loops were measured
        object.__setattr__(r, "loops", np.zeros(0, dtype=bool))
        object.__setattr__(r, "collisions", np.zeros(0, dtype=np.int64))
    c = compare(old, _seeds(0.5, range(2), offset=1), model="m", n_boot=200)
    assert {r.figure for r in c.rows} == {
        "success_rate",
        "within_10cm",
        "median_return",
        "iqm_return",
    }


def test_the_command_reads_two_sweeps_and_names_what_is_missing(tmp_path: Path) -> None:
    from fusionrl.app.cli import app

    for name, p in (("base", 0.3), ("lever", 0.9)):
        evals = tmp_path / name / "evals"
        evals.mkdir(parents=True)
        for seed, rec in _seeds(p, range(3), offset=len(name)).items():
            doc = {**rec.to_dict(), "model": "late-acc", "train_seed": seed}
            (evals / f"late-acc__s{seed}__all.json").write_text(json.dumps(doc))
    args = ["compare", "--base", str(tmp_path / "base"), "--against", str(tmp_path / "lever")]
    result = CliRunner().invoke(app, [*args, "--json", "--out", str(tmp_path / "c.md")])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout.strip().splitlines()[-1])
    assert doc["base_seeds"] == [0, 1, 2] and doc["starts"] == 60
    assert {r["figure"]: r["outcome"] for r in doc["rows"]}["success_rate"] == "better"
    assert "| grips |" in (tmp_path / "c.md").read_text()
    missing = CliRunner().invoke(app, [*args, "--architecture", "single"])
    assert missing.exit_code == 2 and "no records of single (all)" in missing.output
    assert "late-acc (all)" in missing.output
