"""The report: figures from a small fixture, and a table whose numbers are computed by hand."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from fusionrl.app import report
from fusionrl.evaluation import EvalResult


def _record(
    model: str, sensors: str, returns: list[float], dists: list[float], succ: list[bool]
) -> dict:
    res = EvalResult(
        returns=np.asarray(returns, float),
        successes=np.asarray(succ, bool),
        final_distances=np.asarray(dists, float),
        lengths=np.full(len(returns), 100),
        sensors=sensors,
        policy="random" if model == "random" else f"results/{model}.safetensors",
        meta={"model": model},
    )
    return res.to_dict()


FIXTURE = {
    # model, sensors: returns, final distances (m), successes; five shared starts
    ("single", "all"): (
        [-10.0, -8.0, -6.0, -4.0, -2.0],
        [0.3, 0.2, 0.05, 0.01, 0.5],
        [0, 0, 1, 1, 0],
    ),
    ("late-acc", "all"): (
        [-5.0, -4.0, -3.0, -1.0, -2.0],
        [0.02, 0.08, 0.1, 0.4, 0.5],
        [1, 1, 0, 0, 0],
    ),
    ("late-acc", "robot"): (
        [-40.0, -30.0, -20.0, -25.0, -35.0],
        [0.9, 0.8, 0.05, 0.9, 0.9],
        [0, 0, 0, 0, 0],
    ),
    ("acc-dp", "all"): (
        [-5.0, -3.5, -3.0, -1.0, -2.0],
        [0.02, 0.03, 0.04, 0.4, 0.5],
        [1, 1, 1, 0, 0],
    ),
    ("acc-dp", "robot"): (
        [-9.0, -6.0, -5.0, -7.0, -4.0],
        [0.3, 0.05, 0.06, 0.2, 0.2],
        [0, 1, 1, 0, 0],
    ),
    ("random", "all"): (
        [-60.0, -50.0, -45.0, -30.0, -55.0],
        [1.0, 0.7, 0.6, 0.9, 0.8],
        [0, 0, 0, 0, 0],
    ),
}


@pytest.fixture
def evals_dir(tmp_path: Path) -> Path:
    d = tmp_path / "evals"
    d.mkdir()
    for (model, sensors), (r, dist, s) in FIXTURE.items():
        doc = _record(model, sensors, r, dist, [bool(x) for x in s])
        (d / f"{model}__{sensors}.json").write_text(json.dumps(doc))
    (d / "notes.json").write_text("{}")  # not an evaluation record: ignored
    return d


@pytest.fixture
def runs_dir(tmp_path: Path) -> Path:
    runs = tmp_path / "runs"
    # A run that logged JSONL records, with a line cut short by a crash.
    jl = runs / "repro-single"
    jl.mkdir(parents=True)
    summary = {
        "architecture": "single",
        "learner_steps": 30_000,
        "env_steps": 123_456,
        "train_wall_s": 600.2,
        "updates_per_s": 50.0,
        "env_steps_per_s": 205.8,
        "ended_by": "budget",
    }
    (jl / "summary.json").write_text(json.dumps(summary))
    lines = [json.dumps({"learner_steps": s, "learner/avg_max_q": 0.01 * s}) for s in range(50)]
    lines += [
        json.dumps(
            {
                "role": "evaluator",
                "evaluator/learner_step": step,
                "evaluator/success_rate": rate,
                "evaluator/within_10cm": 2 * rate,
            }
        )
        for step, rate in ((10_000, 0.1), (20_000, 0.3), (30_000, 0.25))
    ]
    (jl / "metrics.jsonl").write_text("\n".join(lines) + '\n{"learner_st')
    # A run that logged TensorBoard scalars.
    from tensorboard.compat.proto import event_pb2, summary_pb2
    from tensorboard.summary.writer.event_file_writer import EventFileWriter

    tb = runs / "repro-late-acc" / "tensorboard"
    tb.mkdir(parents=True)
    writer = EventFileWriter(str(tb))
    for step in range(0, 500, 10):
        values = [
            summary_pb2.Summary.Value(tag="learner/teacher_avg_max_q", simple_value=9.0),
            summary_pb2.Summary.Value(tag="learner/avg_max_q", simple_value=-1.0 + step / 500),
        ]
        writer.add_event(
            event_pb2.Event(
                wall_time=time.time(), step=step, summary=summary_pb2.Summary(value=values)
            )
        )
    writer.close()
    # The supervisor's config.toml names the architecture of a run.
    (runs / "repro-late-acc" / "config.toml").write_text('[learner]\narchitecture = "late-acc"\n')
    # A refinement run (Eq. 3): not part of Fig. 3.
    rf = runs / "refine-acc-dp"
    rf.mkdir()
    (rf / "config.toml").write_text('[learner]\narchitecture = "acc-dp"\nmode = "refine"\n')
    (rf / "stats.jsonl").write_text(
        json.dumps({"learner/learner_steps": 1, "learner/avg_max_q": 2.0})
    )
    return runs


def test_table_numbers_equal_hand_computation(evals_dir: Path) -> None:
    rows = {
        (r["model"], r["sensors"]): r for r in report.summary_rows(report.load_evals(evals_dir))
    }
    single = rows[("single", "all")]
    # returns sorted -10 -8 -6 -4 -2: median -6; q25 -8, q75 -4 (linear) -> IQR 4.
    assert single["median_return"] == -6.0
    assert single["iqr_return"] == pytest.approx(4.0)
    assert single["within_10cm"] == pytest.approx(2 / 5)  # 0.05 and 0.01
    assert single["success_rate"] == pytest.approx(2 / 5)
    la = rows[("late-acc", "all")]
    # -5 -4 -3 -2 -1: median -3; q25 = -4, q75 = -2 -> IQR 2; 0.1 m counts as within.
    assert la["median_return"] == pytest.approx(-3.0)
    assert la["iqr_return"] == pytest.approx(2.0)
    assert la["within_10cm"] == pytest.approx(3 / 5)
    assert la["mean_return"] == pytest.approx(-3.0)
    # Table I order, all sensors before robot-only, random last.
    assert [k for k in rows] == [
        ("single", "all"),
        ("late-acc", "all"),
        ("late-acc", "robot"),
        ("acc-dp", "all"),
        ("acc-dp", "robot"),
        ("random", "all"),
    ]
    table = report.markdown_table(list(rows.values()))
    assert "| single | all | 5 | -6.00 | 4.00 | 40% | 40% | -6.00 |" in table


def test_claims_are_checked_against_the_fixture(evals_dir: Path) -> None:
    analysis = report.Analysis(report.load_eval_seeds(evals_dir))
    claims = {c["claim"]: c["verdict"] for c in report.check_claims(analysis)}
    # late-acc is above single on every start (paired: -5 > -10, -4 > -8, ...): every
    # replicate's IQM difference is positive
    assert claims["Fused models beat single (Fig. 4)"] == "holds"
    # late-acc (robot) is above random on every start
    assert claims["late-acc with the robot's sensor alone does worse than random (Fig. 5)"] == (
        "does not hold"
    )
    assert claims["The bigger models are slightly better (Fig. 4)"] == "not measured"
    # five starts and two-point shares: the interval of single's 40% within spans 0.5
    assert claims["More than half of the episodes end within 10 cm (Fig. 6)"] in (
        "undecided",
        "does not hold",
    )


def test_rows_of_another_action_rule_are_shown_but_not_judged(tmp_path: Path) -> None:
    """A MODEL+no-undo row (fusion eval --rule) is in the table; the paper's claims judge the
    Table I models acting greedily, so a rule row does not change a verdict."""
    d = tmp_path / "evals"
    d.mkdir()
    near = ([-3.0] * 5, [0.02, 0.03, 0.04, 0.05, 0.06], [True] * 5)
    far = ([-30.0] * 5, [0.9] * 5, [False] * 5)
    for model, (r, dist, succ) in {"late-acc": near, "late-acc+no-undo": far}.items():
        (d / f"{model}__all.json").write_text(json.dumps(_record(model, "all", r, dist, succ)))
    rows = {(r["model"], r["sensors"]) for r in report.summary_rows(report.load_evals(d))}
    assert ("late-acc+no-undo", "all") in rows
    claims = {
        c["claim"]: c for c in report.check_claims(report.Analysis(report.load_eval_seeds(d)))
    }
    half = claims["More than half of the episodes end within 10 cm (Fig. 6)"]
    assert half["verdict"] == "holds" and "no-undo" not in half["detail"]


def test_curves_from_jsonl_and_tensorboard(runs_dir: Path) -> None:
    curves = {c.label: c for c in report.load_q_curves(runs_dir)}
    assert set(curves) == {"single", "late-acc", "acc-dp (refine)"}
    assert curves["acc-dp (refine)"].mode == "refine"
    assert len(curves["single"].steps) == 50
    assert curves["single"].values[-1] == pytest.approx(0.49)
    assert curves["late-acc"].steps[-1] == 490
    assert curves["late-acc"].values[0] == pytest.approx(-1.0)  # not the teacher's tag


def test_write_report_produces_figures_and_page(
    evals_dir: Path, runs_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "docs"
    written = report.write_report(evals_dir, runs_dir, out)
    for name in report.FIGURES.values():
        png = out / "figures" / name
        assert png.stat().st_size > 1000
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "results.md").read_text()
    assert "| acc-dp | robot | 5 | -6.00 |" in page
    assert "figures/fig5_droppath.png" in page
    assert "fusion eval --weights results/acc-dp.safetensors --sensors robot" in page
    # 30,000 of the paper's 1.5M minibatches: 2%
    assert (
        "| repro-single | single | 30,000 | 2.00% | 123,456 | 600 | 50.0 | 206 | budget |" in page
    )
    summary = json.loads((out / "results_summary.json").read_text())
    assert summary["figures"] == written["figures"]
    assert summary["curves"] == ["single", "late-acc"]  # Table I order; the refine run left out


def test_report_without_runs_skips_fig3(evals_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "docs"
    report.write_report(evals_dir, tmp_path / "no-runs", out)
    assert not (out / "figures" / report.FIGURES["fig3"]).exists()
    assert "no data" in (out / "results.md").read_text()


def test_report_cli(evals_dir: Path, runs_dir: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fusionrl.app.cli import app

    out = tmp_path / "docs"
    args = ["report", "--evals", str(evals_dir), "--runs", str(runs_dir), "--out", str(out)]
    res = CliRunner().invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    assert len(json.loads(res.stdout)["figures"]) == len(report.FIGURES)
    exported = tmp_path / "exported"
    args = ["report", "--evals", str(evals_dir), "--runs", str(exported), "--out", str(out)]
    res = CliRunner().invoke(app, [*args, "--export-from", str(runs_dir)])
    assert res.exit_code == 0, res.output
    # the runs with a summary.json are exported, and the page's training table reads them
    assert sorted(p.name for p in exported.iterdir()) == ["repro-single"]
    assert "| repro-single | single | 30,000 |" in (out / "results.md").read_text()
    missing = CliRunner().invoke(app, ["report", "--evals", str(tmp_path / "none")])
    assert missing.exit_code == 2 and "is not a folder" in missing.output


def test_the_table_shows_the_references_on_the_shipped_starts(tmp_path: Path) -> None:
    """Records of the shipped starts get the scripted and stand-still rows and a score."""
    from fusionrl.app.report import markdown_table, reference_results, summary_rows
    from fusionrl.evaluation import evaluate, load_configs

    configs = load_configs()[:12]
    rec = evaluate("random", configs=configs, seed=4)
    rec.meta["model"] = "random"
    evals = {("random", "all"): rec}
    refs = reference_results(evals)
    assert refs is not None and len(refs["scripted"].returns) == 12
    rows = summary_rows(evals, refs)
    by_model = {r["model"]: r for r in rows}
    assert by_model["scripted (true poses)"]["success_rate"] == 1.0
    assert by_model["stand-still"]["success_rate"] == 0.0
    assert by_model["random"]["normalised_score"] < by_model["stand-still"]["normalised_score"] < 1
    table = markdown_table(rows)
    assert "| stand-still |" in table and "normalised score" in table
    # records of other starts get no references (their scale would be another one)
    other = evaluate("random", configs=configs[::-1].copy(), seed=4)
    assert reference_results({("random", "all"): other}) is None


def test_the_evaluators_learning_curves_per_dqn_run(runs_dir: Path) -> None:
    curves = report.load_eval_curves(runs_dir)
    assert set(curves) == {"single"}  # the only run that logged evaluator records
    assert curves["single"]["step"].tolist() == [10_000, 20_000, 30_000]
    assert curves["single"]["success_rate"].tolist() == [0.1, 0.3, 0.25]
    assert curves["single"]["within_10cm"].tolist() == [0.2, 0.6, 0.5]


def test_export_run_keeps_what_the_report_needs_and_nothing_else(tmp_path: Path) -> None:
    run = tmp_path / "runs" / "repro-late-acc"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "policy.safetensors").write_bytes(b"weights")
    summary = {
        "architecture": "late-acc",
        "learner_steps": 20,
        "env_steps": 160,
        "ended_by": "budget",
        "train_wall_s": 1.5,
    }
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "config.toml").write_text('[learner]\narchitecture = "late-acc"\n')
    records = [{"role": "supervisor", "supervisor/uptime_s": 1.0}]
    for step in (1, 10, 10, 20):  # the step-10 record is republished unchanged
        records.append(
            {
                "role": "learner",
                "learner/learner_steps": step,
                "learner/avg_max_q": step / 3,
                "learner/updates_per_s": 9.0,
            }
        )
    records.append(
        {
            "role": "evaluator",
            "evaluator/learner_step": 10,
            "evaluator/success_rate": 0.5,
            "evaluator/episodes": 50,
        }
    )
    (run / "stats.jsonl").write_text("\n".join(json.dumps(r) for r in records) + '\n{"role": "lear')
    dest = report.export_run(run, tmp_path / "results" / "runs")
    assert dest == tmp_path / "results" / "runs" / "repro-late-acc"
    assert sorted(p.name for p in dest.iterdir()) == [
        "config.toml",
        "scalars.jsonl",
        "summary.json",
    ]
    kept = [json.loads(line) for line in (dest / "scalars.jsonl").read_text().splitlines()]
    assert [r.get("learner/learner_steps") for r in kept] == [1, 10, 20, None]
    assert kept[1] == {
        "role": "learner",
        "learner/learner_steps": 10,
        "learner/avg_max_q": round(10 / 3, 6),
        "wall_s": 0.0,
    }
    assert kept[3] == {
        "role": "evaluator",
        "evaluator/learner_step": 10,
        "evaluator/success_rate": 0.5,
        "wall_s": 0.0,
    }
    # the report reads the export as it reads the run
    assert report.load_runs(dest.parent) == report.load_runs(run.parent)
    (exported,) = report.load_q_curves(dest.parent)
    assert exported.label == "late-acc" and exported.steps.tolist() == [1, 10, 20]
    with pytest.raises(FileNotFoundError, match="summary.json"):
        report.export_run(tmp_path / "runs", tmp_path / "elsewhere")


def test_the_page_links_the_hand_written_discussion_and_leaves_it_alone(
    evals_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "docs"
    report.write_report(evals_dir, None, out)
    assert report.DISCUSSION not in (out / "results.md").read_text()
    (out / report.DISCUSSION).write_text("# Discussion\nby hand\n")
    report.write_report(evals_dir, None, out)
    assert f"]({report.DISCUSSION})" in (out / "results.md").read_text()
    assert (out / report.DISCUSSION).read_text() == "# Discussion\nby hand\n"


def test_the_report_finds_the_starts_its_records_ran_on(tmp_path: Path) -> None:
    """References and strata are computed on the records' own starts: --configs, a sweep's
    starts.json beside evals/, or the shipped file, whichever has the records' digest."""
    from fusionrl.app.report.page import STARTS, records_starts
    from fusionrl.evaluation import EvalResult, configs_digest, draw_configs, save_configs

    fresh = draw_configs(5, seed=11)
    evals_dir = tmp_path / "sweep" / "evals"
    evals_dir.mkdir(parents=True)

    def seeds_on(configs: np.ndarray) -> dict:
        res = EvalResult(
            policy="p",
            sensors="all",
            returns=np.zeros(len(configs)),
            successes=np.zeros(len(configs), bool),
            final_distances=np.ones(len(configs)),
            lengths=np.ones(len(configs), int),
        )
        res.meta.update(configs_sha256=configs_digest(configs), episodes=len(configs))
        return {("single", "all"): {0: res}}

    records = seeds_on(fresh)
    assert records_starts(records, None, evals_dir) is None  # nowhere to find them
    save_configs(tmp_path / "given.json", fresh, seed=11)
    got = records_starts(records, tmp_path / "given.json", evals_dir)
    assert got is not None and np.array_equal(got, fresh)
    save_configs(evals_dir.parent / STARTS, fresh, seed=11)
    got = records_starts(records, None, evals_dir)
    assert got is not None and np.array_equal(got, fresh)
    from fusionrl.evaluation import load_configs

    shipped = load_configs()[:5]
    got = records_starts(seeds_on(shipped), None, evals_dir)
    assert got is not None and np.array_equal(got, shipped)


def test_the_page_names_the_starts_its_records_ran_on(evals_dir: Path, tmp_path: Path) -> None:
    from fusionrl.app.report.page import STARTS
    from fusionrl.evaluation import configs_digest, draw_configs, save_configs

    report.write_report(evals_dir, None, tmp_path / "docs")
    head = (tmp_path / "docs" / "results.md").read_text().splitlines()[2]
    assert "matches none" in head  # the fixture's records carry no digest
    fresh = draw_configs(5, seed=11)
    sweep = tmp_path / "sweep"
    (sweep / "evals").mkdir(parents=True)
    save_configs(sweep / STARTS, fresh, seed=11)
    for (model, sensors), (r, dist, ok) in FIXTURE.items():
        doc = _record(model, sensors, r, dist, [bool(x) for x in ok])
        doc.update(configs_sha256=configs_digest(fresh), episodes=5)
        (sweep / "evals" / f"{model}__{sensors}.json").write_text(json.dumps(doc))
    report.write_report(sweep / "evals", None, tmp_path / "docs2")
    head = (tmp_path / "docs2" / "results.md").read_text().splitlines()[2]
    assert "the 5 fixed start configurations of `" in head and "starts.json`" in head


def test_an_exported_runs_paths_inside_the_checkout_are_relative(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Committed records name no place outside the repository: a run's settings name its
    checkpoints by absolute path, and the export writes those inside the current folder (the
    checkout) relative to it; a path elsewhere is kept as it is."""
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "runs" / "repro-acc-dp"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(
        json.dumps(
            {"architecture": "acc-dp", "teacher": f"{tmp_path}/results/late-acc.safetensors"}
        )
    )
    (run / "config.toml").write_text(
        f'[learner]\ncheckpoint_dir = "{run}/checkpoints"\nteacher = "/elsewhere/t.safetensors"\n'
    )
    dest = report.export_run(run, tmp_path / "results" / "runs")
    kept = (dest / "config.toml").read_text()
    assert 'checkpoint_dir = "runs/repro-acc-dp/checkpoints"' in kept
    assert 'teacher = "/elsewhere/t.safetensors"' in kept
    assert json.loads((dest / "summary.json").read_text())["teacher"] == (
        "results/late-acc.safetensors"
    )
    assert str(tmp_path) not in kept


def test_an_exported_run_keeps_its_active_wall_time_and_the_report_its_time_to_quality(
    tmp_path: Path,
) -> None:
    from fusionrl.app.report.export import MAX_GAP_S, export_run
    from fusionrl.app.report.load import load_seed_curves
    from fusionrl.app.report.tables import time_to_quality_rows, time_to_quality_table

    run = tmp_path / "work" / "late-acc-s0"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({"architecture": "late-acc", "mode": "dqn"}))
    recs, t = [], 1000.0
    for k, rate in enumerate([0.1, 0.3, 0.55, 0.6, 0.85]):
        t += 30.0 if k != 3 else MAX_GAP_S + 500  # stopped before the fourth, then resumed
        recs.append({"role": "learner", "time_s": t - 1, "learner/learner_steps": 5000 * k + 1})
        recs.append(
            {
                "role": "evaluator",
                "time_s": t,
                "evaluator/learner_step": 5000 * (k + 1),
                "evaluator/success_rate": rate,
                "evaluator/within_10cm": rate,
            }
        )
    (run / "stats.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    dest = export_run(run, tmp_path / "runs")
    lines = (dest / "scalars.jsonl").read_text().splitlines()
    walls = [json.loads(line)["wall_s"] for line in lines if "evaluator/success_rate" in line]
    # from the first record; the stopped stretch counts as nothing (its learner record 1 s on)
    assert walls == [1.0, 31.0, 61.0, 62.0, 92.0]
    curves = load_seed_curves(tmp_path / "runs")
    (row,) = time_to_quality_rows(curves)
    assert row["model"] == "late-acc" and row["runs"] == 1
    assert row["reached_50"] == 1 and row["steps_50"]["median"] == 15000
    assert row["wall_s_50"]["median"] == 61.0 and row["wall_s_80"]["median"] == 92.0
    table = time_to_quality_table([row])
    assert "1 of 1: 1.0 min" in table and "25k updates" in table
    never = time_to_quality_rows(
        {"single": [{"step": np.array([5000]), "success_rate": np.array([0.2])}]}
    )
    assert never[0]["reached_50"] == 0 and "0 of 1" in time_to_quality_table(never)


def test_a_second_page_into_the_same_folder_is_refused(evals_dir: Path, tmp_path: Path) -> None:
    """Figures and results_summary.json have fixed names: a second --name into one --out would
    overwrite the first page's figures, so it fails naming the options; the same page again
    and a page into its own folder are fine."""
    from fusionrl.evaluation import EvalError

    out = tmp_path / "docs"
    report.write_report(evals_dir, None, out, name="first.md")
    assert json.loads((out / "results_summary.json").read_text())["page"] == "first.md"
    report.write_report(evals_dir, None, out, name="first.md")  # rebuilt in place
    with pytest.raises(EvalError, match="--out .* holds the page first.md.*--name second.md"):
        report.write_report(evals_dir, None, out, name="second.md")
    assert not (out / "second.md").exists()
    report.write_report(evals_dir, None, tmp_path / "other", name="second.md")
    (out / "first.md").unlink()  # the first page gone: the folder is free again
    report.write_report(evals_dir, None, out, name="second.md")


def test_reproduce_a_row_names_the_weights_the_results_keep(tmp_path: Path) -> None:
    """A sweep's record names the run folder it was evaluated from, which a fresh clone lacks;
    where the results keep that run's weights (runs/<run>/policy.safetensors), the page's
    command names the kept copy, and where they do not it stays the record's own."""
    evals, runs = tmp_path / "evals", tmp_path / "runs"
    evals.mkdir()
    for model, seed in (("late-acc", 0), ("single", 0)):
        r, dist, s = FIXTURE[("late-acc", "all")]
        doc = _record(model, "all", r, dist, [bool(x) for x in s])
        weights = f"runs/sweep/x/{model}-s{seed}/checkpoints/best.safetensors"
        doc.update(
            weights=weights,
            run=f"{model}-s{seed}",
            train_seed=seed,
            command=f"fusion eval --weights {weights} --sensors all --label {model}",
        )
        (evals / f"{model}__s{seed}__all.json").write_text(json.dumps(doc))
    (runs / "late-acc-s0").mkdir(parents=True)
    (runs / "late-acc-s0" / "policy.safetensors").write_bytes(b"kept")
    report.write_report(evals, runs, tmp_path / "docs")
    page = (tmp_path / "docs" / "results.md").read_text()
    kept = runs / "late-acc-s0" / "policy.safetensors"
    assert f"fusion eval --weights {kept} --sensors all --label late-acc" in page
    assert "runs/sweep/x/late-acc-s0/checkpoints" not in page
    single = "runs/sweep/x/single-s0/checkpoints/best.safetensors"
    assert f"fusion eval --weights {single} --sensors all --label single" in page


def test_report_on_records_without_figure_5s_rows(tmp_path: Path) -> None:
    """Records of a model Fig. 5 does not show (late-acc under another action rule alone):
    the page is written, Fig. 5 says it has no data, and the other figures are drawn."""
    evals = tmp_path / "evals"
    evals.mkdir()
    r, dist, s = FIXTURE[("late-acc", "all")]
    doc = _record("late-acc+no-undo", "all", r, dist, [bool(x) for x in s])
    (evals / "late-acc+no-undo__all.json").write_text(json.dumps(doc))
    out = tmp_path / "docs"
    written = report.write_report(evals, None, out)
    page = (out / "results.md").read_text()
    assert "fig5" not in written["figures"]
    assert (
        "Fig. 5: late-acc and acc-dp, all sensors and robot only, beside single and random: no data"
        in page
    )
    for fig in ("fig4", "fig6"):
        assert (out / "figures" / report.FIGURES[fig]).stat().st_size > 1000
