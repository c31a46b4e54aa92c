"""`fusion sweep` (fusionrl/app/sweep/) over a fake trainer: the plan, skipping what is complete,
resuming what was interrupted, refining acc-dp from the same seed's late-acc, the records and
exports the report reads. The real commands run in tests/integration/test_sweep_train.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fusionrl.app.sweep import (
    SENSOR_SETS,
    SweepError,
    SweepPlan,
    default_jobs,
    job_state,
    parse_models,
    parse_seeds,
    plan_jobs,
    run_sweep,
)


def _opt(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


class FakeFusion:
    """Stands in for the `fusion` processes: writes what train, refine and eval would write.
    ``interrupt`` names runs whose next training stops half-way (exit 130, as Ctrl-C)."""

    def __init__(self, interrupt: set[str] | None = None) -> None:
        self.calls: list[list[str]] = []
        self.interrupt = set(interrupt or ())

    def __call__(self, argv: list[str], log: Path) -> tuple[int, float]:
        self.calls.append(argv)
        command = argv[3]  # python -m fusionrl <command>
        if command in ("train", "refine"):
            return self._train(argv, command), 1.5
        return self._eval(argv), 0.5

    def _train(self, argv: list[str], command: str) -> int:
        run = _opt(argv, "--run")
        run_dir = Path(_opt(argv, "--runs-dir")) / run
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        (run_dir / "config.toml").write_text('[learner]\narchitecture = "x"\n')
        if run in self.interrupt:
            self.interrupt.discard(run)
            (run_dir / "summary.json").write_text(json.dumps({"ended_by": "interrupted"}))
            return 130
        (run_dir / "checkpoints" / "best.safetensors").write_bytes(b"weights")
        summary = {
            "ended_by": "budget",
            "learner_steps": 300,
            "env_steps": 2400,
            "seed": int(_opt(argv, "--seed")),
            "architecture": "acc-dp" if command == "refine" else _opt(argv, "--architecture"),
        }
        if command == "refine":
            Path(_opt(argv, "--out")).write_bytes(b"refined")
            summary["refined_weights"] = _opt(argv, "--out")
            summary["mode"] = "refine"
        (run_dir / "summary.json").write_text(json.dumps(summary))
        (run_dir / "stats.jsonl").write_text(
            json.dumps(
                {
                    "role": "evaluator",
                    "evaluator/learner_step": 300,
                    "evaluator/success_rate": 0.5,
                    "evaluator/within_10cm": 0.6,
                }
            )
            + "\n"
        )
        return 0

    def _eval(self, argv: list[str]) -> int:
        dest = Path(_opt(argv, "--out-dir"))
        dest.mkdir(parents=True, exist_ok=True)
        label = _opt(argv, "--label")
        sets = SENSOR_SETS if _opt(argv, "--sensors") == "each" else ("all",)
        rng = np.random.default_rng(len(self.calls))
        for sensors in sets:
            n = 6
            doc = {
                "schema": "fusion.eval/1",
                "policy": argv[4],
                "sensors": sensors,
                "model": label,
                "configs_sha256": "fixed",
                "episodes": n,
                "returns": rng.normal(-20, 5, n).tolist(),
                "successes": [True, False] * 3,
                "final_distances_m": [0.05, 0.5] * 3,
                "lengths": [100] * n,
            }
            (dest / f"{label}__{sensors}.json").write_text(json.dumps(doc))
        return 0


def _plan(tmp_path: Path, **kw: object) -> SweepPlan:
    base: dict[str, object] = {
        "models": ("single", "late-acc", "acc-dp"),
        "seeds": (0, 1),
        "out": tmp_path / "results",
        "work": tmp_path / "work",
        "updates": 300,
    }
    base.update(kw)
    return SweepPlan(**base)  # type: ignore[arg-type]


def _trained(fake: FakeFusion) -> list[str]:
    return [
        _opt(c, "--run") + (" resume" if "--resume" in c else "")
        for c in fake.calls
        if c[3] in ("train", "refine")
    ]


def test_options_are_parsed_and_bad_ones_name_the_option() -> None:
    assert parse_seeds("0-2,5") == [0, 1, 2, 5] and parse_seeds("3") == [3]
    for bad in ("2-1", "a", "1,1", "-1", ""):
        with pytest.raises(SweepError, match="--seeds"):
            parse_seeds(bad)
    assert parse_models("single,late-acc") == ["single", "late-acc"]
    assert parse_models("late-acc,single") == ["single", "late-acc"]  # Table I's order
    assert len(parse_models("all")) == 7
    # the variant beside Table I: only when named, after Table I's seven
    assert "late-acc-prev" not in parse_models("all")
    assert parse_models("late-acc-prev,all")[-2:] == ["acc-dp", "late-acc-prev"]
    assert parse_models("late-acc-prev,single") == ["single", "late-acc-prev"]
    with pytest.raises(SweepError, match="--architecture 'late-ac'"):
        parse_models("late-ac")
    assert (default_jobs(1), default_jobs(2), default_jobs(3), default_jobs(16)) == (1, 1, 1, 8)


def test_acc_dp_brings_its_teacher_and_jobs_go_seed_by_seed(tmp_path: Path) -> None:
    jobs = plan_jobs(_plan(tmp_path, models=("acc-dp",)))
    assert [j.run for j in jobs] == ["late-acc-s0", "acc-dp-s0", "late-acc-s1", "acc-dp-s1"]


def test_a_sweep_trains_evaluates_and_exports_every_job(tmp_path: Path) -> None:
    fake = FakeFusion()
    plan = _plan(tmp_path)
    lines: list[str] = []
    result = run_sweep(plan, execute=fake, say=lines.append)
    assert {e["state"] for e in result["jobs"].values()} == {"done"}
    assert sorted(_trained(fake)) == sorted(
        ["single-s0", "late-acc-s0", "acc-dp-s0", "single-s1", "late-acc-s1", "acc-dp-s1"]
    )
    refine = next(c for c in fake.calls if c[3] == "refine" and "acc-dp-s1" in c)
    assert _opt(refine, "--teacher").endswith("late-acc-s1/checkpoints/best.safetensors")
    assert _opt(refine, "--updates") == "300" and _opt(refine, "--seed") == "1"
    train = next(c for c in fake.calls if c[3] == "train" and "single-s0" in c)
    assert _opt(train, "--seed") == "0" and _opt(train, "--architecture") == "single"
    out = plan.out
    for run in ("single-s0", "acc-dp-s1"):
        assert sorted(p.name for p in (out / "runs" / run).iterdir()) == [
            "config.toml",
            "policy.safetensors",  # every run's delivered weights
            "scalars.jsonl",
            "summary.json",
        ]
    record = json.loads((out / "evals" / "late-acc__s1__robot.json").read_text())
    assert record["train_seed"] == 1 and record["model"] == "late-acc"
    assert (out / "evals" / "random__all.json").is_file()
    progress = json.loads((out / "sweep.json").read_text())
    assert progress["jobs"]["single-s0"]["train_cpu_s"] == 1.5
    assert progress["plan"]["seeds"] == [0, 1]
    assert any(line.startswith("[6/6 done,") for line in lines)
    # the report reads the sweep's results folder as it is
    from fusionrl.app import report

    seeds = report.load_eval_seeds(out / "evals")
    assert sorted(seeds[("late-acc", "all")]) == [0, 1]
    page = report.write_report(out / "evals", out / "runs", tmp_path / "docs")
    assert any("2 of 5 seeds (0, 1)" in line for line in page["missing"])


def test_a_sweep_reports_its_jobs_done_for_a_progress_bar(tmp_path: Path) -> None:
    counts: list[tuple[int, int]] = []
    run_sweep(
        _plan(tmp_path),
        execute=FakeFusion(),
        say=lambda _: None,
        on_done=lambda done, total: counts.append((done, total)),
    )
    assert counts[-1] == (6, 6)
    assert [d for d, _ in counts] == sorted(d for d, _ in counts)  # never goes back
    assert {t for _, t in counts} == {6}


def test_an_interrupted_sweep_skips_what_is_complete_and_resumes_the_rest(
    tmp_path: Path,
) -> None:
    plan = _plan(tmp_path)
    first = FakeFusion(interrupt={"late-acc-s1"})
    result = run_sweep(plan, execute=first, say=lambda _: None)
    states = {run: e["state"] for run, e in result["jobs"].items()}
    assert states["late-acc-s1"] == "failed" and states["acc-dp-s1"] == "failed"
    assert states["single-s1"] == "done" and states["acc-dp-s0"] == "done"
    late = next(j for j in plan_jobs(plan) if j.run == "late-acc-s1")
    assert job_state(late) == "resume"
    # a finished run whose records went missing is evaluated again, not trained
    (plan.out / "evals" / "single__s0__robot.json").unlink()
    second = FakeFusion()
    result = run_sweep(plan, execute=second, say=lambda _: None)
    assert {e["state"] for e in result["jobs"].values()} <= {"done", "skipped"}
    assert _trained(second) == ["late-acc-s1 resume", "acc-dp-s1"]
    evaluated = [_opt(c, "--label") for c in second.calls if c[3] == "eval"]
    assert sorted(evaluated) == ["acc-dp", "late-acc", "single"]
    # a third run has nothing left to do
    third = FakeFusion()
    run_sweep(plan, execute=third, say=lambda _: None)
    assert third.calls == []


def test_sweep_cli_dry_run_and_bad_values(tmp_path: Path) -> None:
    from fusionrl.app.cli import app

    out = tmp_path / "results"
    res = CliRunner().invoke(
        app,
        [
            "sweep",
            "--architecture",
            "late-acc",
            "--seeds",
            "0-1",
            "--out-dir",
            str(out),
            "--dry-run",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "late-acc-s1" in res.output and "--seed 1" in res.output
    bad = CliRunner().invoke(app, ["sweep", "--seeds", "x", "--out-dir", str(out)])
    assert bad.exit_code == 2 and "--seeds" in bad.output
    bad = CliRunner().invoke(app, ["sweep", "--preset", "fast", "--out-dir", str(out)])
    assert bad.exit_code == 2 and "--preset" in bad.output


def test_no_job_starts_after_stop_after_s_and_the_next_run_does_them(tmp_path: Path) -> None:
    plan = _plan(tmp_path, models=("single",), stop_after_s=0.0)
    lines: list[str] = []
    fake = FakeFusion()
    result = run_sweep(plan, execute=fake, say=lines.append)
    assert _trained(fake) == [] and any("2 left for the next run" in x for x in lines)
    assert {e["state"] for e in result["jobs"].values()} == {"pending"}
    again = FakeFusion()
    run_sweep(_plan(tmp_path, models=("single",)), execute=again, say=lambda _: None)
    assert _trained(again) == ["single-s0", "single-s1"]


def test_fresh_starts_are_kept_with_the_results_and_every_evaluation_runs_on_them(
    tmp_path: Path,
) -> None:
    from fusionrl.app.sweep import STARTS, check_starts, eval_argv
    from fusionrl.evaluation import draw_configs, save_configs

    starts = tmp_path / "fresh.json"
    save_configs(starts, draw_configs(4, seed=7), seed=7)
    plan = _plan(tmp_path, models=("single",), seeds=(0,), configs=starts)
    fake = FakeFusion()
    run_sweep(plan, execute=fake, say=lambda _: None)
    kept = plan.out / STARTS
    assert kept.read_bytes() == starts.read_bytes()
    evals = [c for c in fake.calls if c[3] == "eval"]
    assert len(evals) == 2  # the random baseline and single-s0
    assert all(_opt(c, "--starts") == str(kept) for c in evals)
    # the same command later, without --starts, stays on the folder's starts
    later = _plan(tmp_path, models=("single",), seeds=(0,))
    assert _opt(eval_argv(later, "w", tmp_path, label="x"), "--starts") == str(kept)
    # other starts into the same results folder are refused, naming the option
    other = tmp_path / "other.json"
    save_configs(other, draw_configs(4, seed=8), seed=8)
    with pytest.raises(SweepError, match="--starts .*differs"):
        check_starts(_plan(tmp_path, configs=other))
    with pytest.raises(SweepError, match="--starts"):
        check_starts(_plan(tmp_path, configs=tmp_path / "missing.json"))
    # without --starts and no starts.json, the shipped starts: no --starts at all
    shipped = _plan(tmp_path / "elsewhere", models=("single",))
    assert "--starts" not in eval_argv(shipped, "w", tmp_path, label="x")


def test_fusion_starts_draws_a_fresh_set_that_fusion_eval_reads(tmp_path: Path) -> None:
    from fusionrl.app.cli import app
    from fusionrl.evaluation import draw_configs, load_configs

    out = tmp_path / "starts.json"
    res = CliRunner().invoke(app, ["starts", "--episodes", "3", "--seed", "5", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert np.array_equal(load_configs(out), draw_configs(3, seed=5))
    assert json.loads(out.read_text())["seed"] == 5
    bad = CliRunner().invoke(app, ["starts", "--episodes", "0", "--seed", "5", "--out", str(out)])
    assert bad.exit_code == 2 and "--episodes" in bad.output


def test_a_stopped_sweep_starts_no_new_job_and_the_next_run_resumes_the_stopped_one(
    tmp_path: Path,
) -> None:
    """Ctrl-C reaches the sweep and its running job alike: the job ends (exit 130) and is left
    interrupted, not failed, no other job starts, and the sweep says it was stopped."""
    import threading

    plan = _plan(tmp_path)
    stop = threading.Event()
    fake = FakeFusion(interrupt={"late-acc-s0"})

    def execute(argv: list[str], log: Path) -> tuple[int, float]:
        if argv[3] == "train" and _opt(argv, "--run") == "late-acc-s0":
            stop.set()  # the signal arrived while this job trained
        return fake(argv, log)

    result = run_sweep(plan, execute=execute, say=lambda _: None, stop=stop)
    states = {run: e["state"] for run, e in result["jobs"].items()}
    assert result["stopped"] is True
    assert states["single-s0"] == "done" and states["late-acc-s0"] == "interrupted"
    assert {states[r] for r in ("acc-dp-s0", "single-s1", "late-acc-s1", "acc-dp-s1")} == {
        "pending"
    }
    assert _trained(fake) == ["single-s0", "late-acc-s0"]
    again = FakeFusion()
    result = run_sweep(plan, execute=again, say=lambda _: None, stop=threading.Event())
    assert result["stopped"] is False
    assert _trained(again)[0] == "late-acc-s0 resume"
    assert {e["state"] for e in result["jobs"].values()} <= {"done", "skipped"}


def test_a_stop_reaches_the_running_job_although_the_signal_went_to_the_sweep_alone(
    tmp_path: Path,
) -> None:
    """``kill PID`` of the sweep signals it, not its job: the sweep sends the job SIGTERM
    itself, so the job checkpoints and ends now instead of training to its end."""
    import sys
    import threading
    import time

    from fusionrl.app.sweep import execute_process

    script = (
        "import signal, sys, time\n"
        "signal.signal(signal.SIGTERM, lambda *_: sys.exit(130))\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    stop = threading.Event()
    threading.Timer(1.0, stop.set).start()
    t0 = time.monotonic()
    code, cpu = execute_process([sys.executable, "-c", script], tmp_path / "job.log", stop=stop)
    assert code == 130 and time.monotonic() - t0 < 20
    assert "ready" in (tmp_path / "job.log").read_text() and cpu >= 0.0
    code, _ = execute_process([sys.executable, "-c", "pass"], tmp_path / "ok.log")
    assert code == 0


def test_a_sweep_run_again_on_a_subset_keeps_the_other_jobs_and_refuses_another_recipe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_sweep(
        _plan(tmp_path, models=("single",), seeds=(0, 1)), execute=FakeFusion(), say=lambda _: None
    )
    fake = FakeFusion()
    result = run_sweep(
        _plan(tmp_path, models=("late-acc",), seeds=(2,)), execute=fake, say=lambda _: None
    )
    assert list(result["jobs"]) == ["late-acc-s2"] and _trained(fake) == ["late-acc-s2"]
    doc = json.loads((tmp_path / "results" / "sweep.json").read_text())
    # the first run's jobs keep their state and their CPU time; the plan covers both runs
    assert doc["jobs"]["single-s1"]["state"] == "done"
    assert doc["jobs"]["single-s1"]["train_cpu_s"] == 1.5
    assert set(doc["jobs"]) == {"single-s0", "single-s1", "late-acc-s2"}
    assert doc["plan"]["models"] == ["single", "late-acc"] and doc["plan"]["seeds"] == [0, 1, 2]
    # one folder, one recipe: another --set (or preset, or budget) into it fails at once
    for other, option in (
        ({"sets": ("learner.gamma=0.9",)}, "--set"),
        ({"updates": 400}, "--updates"),
        ({"preset": "quality"}, "--preset"),
    ):
        fake = FakeFusion()
        with pytest.raises(SweepError, match=option):
            run_sweep(_plan(tmp_path, **other), execute=fake, say=lambda _: None)
        assert fake.calls == []
    # the same preset name whose settings changed since (the recipe moved on) is refused too
    from fusionrl.core.config import presets

    local = presets.PRESETS["local"]
    monkeypatch.setitem(
        presets.PRESETS, "local", {**local, "learner": {**local["learner"], "gamma": 0.9}}
    )
    fake = FakeFusion()
    with pytest.raises(SweepError, match="--preset local: its settings changed"):
        run_sweep(_plan(tmp_path, models=("single",)), execute=fake, say=lambda _: None)
    assert fake.calls == []


def test_a_teachers_weights_are_kept_with_the_results_for_a_later_sitting(tmp_path: Path) -> None:
    """The work folder is not committed: a later sitting on another checkout has only the
    results. acc-dp refines from the late-acc weights kept there; where they are lost too, the
    late-acc is trained again rather than acc-dp left without a teacher."""
    import shutil

    plan = _plan(tmp_path, models=("late-acc", "acc-dp"), seeds=(0,))
    run_sweep(plan, execute=FakeFusion(), say=lambda _: None)
    late, student = plan_jobs(plan)
    assert late.kept_weights.read_bytes() == b"weights"  # the fake's best.safetensors
    # every run's delivered weights are kept, the refined student's too
    assert student.kept_weights.is_file()
    assert student.kept_weights.read_bytes() == student.weights.read_bytes()
    # a new checkout: no work folder, and acc-dp's results not there yet
    shutil.rmtree(plan.work)
    shutil.rmtree(student.exported)
    later = FakeFusion()
    result = run_sweep(plan, execute=later, say=lambda _: None)
    assert _trained(later) == ["acc-dp-s0"]
    refine = next(c for c in later.calls if c[3] == "refine")
    assert _opt(refine, "--teacher") == str(late.kept_weights)
    assert result["jobs"]["acc-dp-s0"]["state"] == "done"
    # the teacher's weights lost everywhere: late-acc trained again, then acc-dp from it
    shutil.rmtree(plan.work)
    shutil.rmtree(student.exported)
    late.kept_weights.unlink()
    lines: list[str] = []
    again = FakeFusion()
    result = run_sweep(plan, execute=again, say=lines.append)
    assert _trained(again) == ["late-acc-s0", "acc-dp-s0"]
    assert any("weights are lost" in x for x in lines)
    entry = result["jobs"]["late-acc-s0"]  # the lost run's seconds kept apart from the new one's
    assert entry["train_cpu_s"] == 1.5 and entry["replaced_train_cpu_s"] == 1.5
    assert {e["state"] for e in result["jobs"].values()} == {"done"}
    assert late.kept_weights.is_file()
    # without acc-dp to refine, a late-acc without weights stays complete
    shutil.rmtree(plan.work)
    late.kept_weights.unlink()
    alone = FakeFusion()
    run_sweep(_plan(tmp_path, models=("late-acc",), seeds=(0,)), execute=alone, say=lambda _: None)
    assert _trained(alone) == []
