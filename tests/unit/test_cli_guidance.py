"""What `fusion` shows a new user: choices that help lists, completion offers and a wrong value
names; the commands of `fusion --help` in panels, the main job first; help text that rich does
not eat; outputs that land under runs/ unless a path is given; the renamed options still working
with a warning; --json where a command prints a result; render's choice of start, sensors and
rule; an actor's epsilon only where it explores (docs/cli.md)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.core import TyperGroup
from typer.testing import CliRunner

from fusionrl.app.cli import PANELS, app
from fusionrl.core.spec import ARCHITECTURES, VARIANT_ARCHITECTURES

WIDE = 400  # no wrapping inside a name in rich's boxes


def _run(args: list[str], **kwargs: Any) -> Any:
    return CliRunner().invoke(app, args, terminal_width=WIDE, **kwargs)


def _flat(text: str) -> str:
    return " ".join(text.replace("│", " ").split())


def test_a_wrong_architecture_is_refused_naming_the_option_and_all_seven() -> None:
    result = _run(["eval", "--weights", "random", "--architecture", "nope"])
    assert result.exit_code == 2
    out = _flat(result.output)
    assert "'--architecture'" in out and "'nope' is not one of" in out
    assert all(f"'{name}'" in out for name in ARCHITECTURES), out
    assert len(ARCHITECTURES) == 7


@pytest.mark.parametrize(
    ("args", "option", "valid"),
    [
        (["train", "--preset", "fast"], "--preset", ("local", "quality", "paper")),
        (["eval", "--weights", "random", "--device", "tpu"], "--device", ("auto", "cpu", "cuda")),
        (["eval", "--weights", "random", "--sensors", "left"], "--sensors", ("robot+corner1",)),
        (["render", "--backend", "mujoco"], "--backend", ("pybullet", "vector")),
        (["eval", "--weights", "random", "--rule", "sticky"], "--rule", ("no-undo", "no-loop")),
        (["robot", "sensor", "--sensor", "corner3"], "--sensor", ("corner1", "corner2")),
        (["robot", "policy", "--wire", "ros1"], "--wire", ("fusion", "ros2")),
        (["actor", "--policy", "boltzmann"], "--policy", ("epsilon-greedy", "greedy")),
    ],
)
def test_a_wrong_choice_fails_at_start_listing_the_valid_ones(
    args: list[str], option: str, valid: tuple[str, ...]
) -> None:
    result = _run(args)
    assert result.exit_code == 2
    out = _flat(result.output)
    assert f"'{option}'" in out and all(f"'{v}'" in out for v in valid), out


def _param(path: tuple[str, ...], option: str) -> tuple[Any, Any]:
    cmd: Any = typer.main.get_command(app)
    ctx: Any = None
    for name in path:
        ctx = cmd.make_context(name, [], parent=ctx, resilient_parsing=True)
        cmd = cmd.commands[name] if isinstance(cmd, TyperGroup) else cmd
    ctx = cmd.make_context(path[-1], [], parent=ctx, resilient_parsing=True)
    return ctx, next(p for p in cmd.params if option in p.opts)


def test_completion_offers_the_seven_networks_and_the_variants() -> None:
    for path in (("train",), ("eval",), ("learner",), ("bench", "learner")):
        ctx, param = _param(path, "--architecture")
        offered = [c.value for c in param.shell_complete(ctx, "")]
        assert offered == [*ARCHITECTURES, *VARIANT_ARCHITECTURES], path
    ctx, param = _param(("train",), "--architecture")
    assert [c.value for c in param.shell_complete(ctx, "late-")] == [
        "late-concat",
        "late-conv",
        "late-acc",
        "late-acc-prev",
    ]


def test_the_shell_completion_of_fusion_offers_the_seven_networks_and_the_variants() -> None:
    result = CliRunner().invoke(
        app,
        [],
        prog_name="fusion",
        env={
            "_FUSION_COMPLETE": "complete_bash",
            "COMP_WORDS": "fusion train --architecture ",
            "COMP_CWORD": "3",
        },
    )
    assert result.exit_code == 0, result.output
    assert result.output.split() == [*ARCHITECTURES, *VARIANT_ARCHITECTURES]


def test_fusion_help_puts_the_commands_in_panels_the_main_job_first() -> None:
    out = _run(["--help"]).output
    panels = re.findall(r"╭─ ([A-Za-z ]+?) ─", out)
    assert panels == ["Options", *PANELS], panels
    rows = [m.group(1) for m in re.finditer(r"^│ (\w[\w-]*) ", out, re.M)]
    commands = [r for r in rows if not r.startswith("-")]
    assert commands[0] == "train"
    assert commands == [c for names in PANELS.values() for c in names]
    registered = set(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert registered == set(commands), registered ^ set(commands)


def _all_commands() -> list[tuple[tuple[str, ...], Any]]:
    out = []

    def walk(cmd: Any, path: tuple[str, ...]) -> None:
        if path:
            out.append((path, cmd))
        if isinstance(cmd, TyperGroup):
            for name, sub in cmd.commands.items():
                walk(sub, (*path, name))

    walk(typer.main.get_command(app), ())
    return out


def test_no_help_text_holds_a_backtick_or_loses_a_bracketed_word() -> None:
    ticks = [
        " ".join(path)
        for path, cmd in _all_commands()
        for text in (cmd.help or "", *(getattr(p, "help", None) or "" for p in cmd.params))
        if "`" in text
    ]
    assert not ticks, ticks
    for path, cmd in _all_commands():
        result = _run([*path, "--help"])
        assert result.exit_code == 0, path
        shown = _flat(result.output)
        assert "`" not in shown, path
        for word in re.findall(r"\\?\[([a-z][\w/.-]*)\]", cmd.help or ""):
            assert f"[{word}]" in shown, (path, word)


def test_eval_help_keeps_its_words() -> None:
    shown = _flat(_run(["eval", "--help"]).output)
    assert "the arena section of --config" in shown
    assert "( of --config" not in shown


@pytest.mark.parametrize(
    ("module", "name", "default"),
    [
        ("fusionrl.app.report_cli", "DEFAULT_REPORT_DIR", "runs/report"),
        ("fusionrl.app.refine_cli", "DEFAULT_REFINED", "runs/refine/acc-dp.safetensors"),
        ("fusionrl.app.probe_cli", "DEFAULT_CURVES", "runs/curves/curves.png"),
        ("fusionrl.app.sweep_cli", "DEFAULT_RESULTS", "runs/results/sweep"),
        ("fusionrl.app.deploy_cli", "DEFAULT_ROUTER_CONFIG_DIR", "runs/deploy/zenoh"),
    ],
)
def test_an_output_default_lands_under_runs(module: str, name: str, default: str) -> None:
    import importlib

    path = getattr(importlib.import_module(module), name)
    assert path == Path(default) and not path.is_absolute() and path.parts[0] == "runs"


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def test_the_default_outputs_write_nothing_under_docs_or_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """In a folder laid out as a checkout: render-router-config, curves and report with their
    defaults write under runs/, and docs/ and results/ stay as they were."""
    for keep in ("docs/results.md", "results/acc-dp.safetensors", "deploy/zenoh/acl.json5"):
        (tmp_path / keep).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / keep).write_text("committed\n")
    before = _files(tmp_path)
    monkeypatch.chdir(tmp_path)
    probe = tmp_path / "p__seed0.jsonl"
    probe.write_text(
        json.dumps({"update": 10, "within_10cm": 0.1, "success_rate": 0.0, "median_return": -9})
        + "\n"
    )
    assert _run(["deploy", "render-router-config"]).exit_code == 0
    curves = _run(["curves", str(probe)])
    assert curves.exit_code == 0, curves.output
    (tmp_path / "evals").mkdir()
    report = _run(["report", "--evals", "evals"])
    written = _files(tmp_path) - before - {probe.name}
    assert {"runs/deploy/zenoh/acl.json5", "runs/curves/curves.png"} <= written, written
    assert all(w.startswith("runs/") for w in written), written
    for keep in ("docs/results.md", "results/acc-dp.safetensors", "deploy/zenoh/acl.json5"):
        assert (tmp_path / keep).read_text() == "committed\n", keep
    assert report.exit_code != 0 or (tmp_path / "runs/report/results.md").is_file()


@pytest.mark.parametrize(
    ("args", "warning"),
    [
        (
            ["eval", "--configs", "S.json", "--weights", "random"],
            "--configs is deprecated, use --starts",
        ),
        (
            ["compare", "--against-model", "x", "--base", "b", "--against", "a"],
            "--against-model is deprecated, use --against-architecture",
        ),
        (
            ["sweep", "--models", "single", "--dry-run"],
            "--models is deprecated, use --architecture",
        ),
        (
            ["sweep", "--stop-after-s", "5", "--dry-run"],
            "--stop-after-s is deprecated, use --duration-s",
        ),
        (["sweep", "--out", "runs/x", "--dry-run"], "--out is deprecated, use --out-dir"),
        (["report", "--out", "runs/x", "--evals", "nowhere"], "--out is deprecated, use --out-dir"),
        (
            ["render", "--out", "runs/x", "--backend", "mujoco"],
            "--out is deprecated, use --out-dir",
        ),
        (
            ["robot", "crosscheck", "--seeds", "2", "--weights", "none.safetensors"],
            "--seeds is deprecated, use --seed-count",
        ),
        (
            ["robot", "crosscheck", "--loss", "0.2", "--weights", "none.safetensors"],
            "--loss is deprecated, use --loss-p",
        ),
        (
            ["robot", "plant", "--configs", "S.json", "--help"],
            "--configs is deprecated, use --starts",
        ),
        (
            ["bench", "replay", "--sample-s", "1", "--help"],
            "--sample-s is deprecated, use --duration-s",
        ),
    ],
)
def test_a_renamed_option_still_parses_with_a_warning(
    args: list[str], warning: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = _run(args)
    assert warning in result.stderr, result.stderr
    assert "No such option" not in result.output, result.output


def test_the_old_names_reach_the_command_as_the_new_ones() -> None:
    from fusionrl.app.aliases import rewrite

    cmds = dict(_all_commands())
    args, warnings = rewrite(
        ("sweep",),
        ["--models", "late-acc,single", "--stop-after-s=60", "--configs", "s.json"],
        cmds[("sweep",)],
    )
    assert args == [
        "--architecture",
        "late-acc",
        "--architecture",
        "single",
        "--duration-s=60",
        "--starts",
        "s.json",
    ]
    assert len(warnings) == 4 and "repeat --architecture" in warnings[1]
    args, _ = rewrite(
        ("robot", "crosscheck"), ["--seeds", "3", "--loss=0.3"], cmds[("robot", "crosscheck")]
    )
    assert args == ["--seed-count", "3", "--loss-p=0.3"]  # a count stays a count
    args, warnings = rewrite(("eval",), ["--sensors", "all,robot"], cmds[("eval",)])
    assert args == ["--sensors", "all", "--sensors", "robot"] and warnings


def test_sweep_dry_run_under_the_old_names_plans_the_same_jobs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    new = _run(["sweep", "--architecture", "single", "--seeds", "0", "--dry-run"])
    old = _run(["sweep", "--models", "single", "--seeds", "0", "--dry-run"])
    assert new.exit_code == old.exit_code == 0, old.output
    assert new.stdout == old.stdout and "single-s0" in new.stdout
    assert "runs/sweep/sweep" in new.stdout  # run folders of the default runs/results/sweep


def test_actor_refuses_greedy_with_an_epsilon() -> None:
    result = _run(["actor", "--policy", "greedy", "--epsilon", "0.05"])
    assert result.exit_code == 2
    assert "--policy greedy" in result.stderr and "--epsilon 0.05" in result.stderr


def test_actor_epsilon_is_a_fixed_epsilon_greedy(monkeypatch: pytest.MonkeyPatch) -> None:
    import fusionrl.actors.actor as actor_mod

    seen: list[Any] = []

    def fake_run_actor(settings: Any, **kwargs: Any) -> dict[str, Any]:
        seen.append(settings.actor)
        return {}

    monkeypatch.setattr(actor_mod, "run_actor", fake_run_actor)
    assert _run(["actor", "--epsilon", "0.05"]).exit_code == 0
    assert _run(["actor", "--policy", "greedy"]).exit_code == 0
    assert _run(["actor"]).exit_code == 0
    fixed, greedy, annealed = seen
    assert (fixed.policy, fixed.greedy_epsilon) == ("greedy", 0.05)
    assert (greedy.policy, greedy.greedy_epsilon) == ("greedy", 0.0)
    assert annealed.policy == "epsilon-greedy"


def test_render_plays_a_chosen_start_under_a_rule_and_prints_json(tmp_path: Path) -> None:
    from fusionrl.evaluation import load_configs, save_configs
    from fusionrl.models import make_q_network, weights

    w = tmp_path / "w.safetensors"
    weights.save(
        w, make_q_network("single", seed=0), architecture="single", version=1, learner_step=0
    )
    starts = tmp_path / "s.json"
    save_configs(starts, load_configs()[:3])
    env = {"FUSION_ARENA__MAX_EPISODE_STEPS": "4"}
    args = ["render", "--out-dir", str(tmp_path / "r"), "--weights", str(w), "--json"]
    result = _run(
        [
            *args,
            "--rule",
            "no-undo",
            "--sensors",
            "robot",
            "--starts",
            str(starts),
            "--start-index",
            "2",
        ],
        env=env,
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert (doc["action_rule"], doc["sensors"], doc["start"]) == ("no-undo", "robot", 2)
    assert Path(doc["gif"]).is_file() and doc["steps"] <= 4
    beyond = _run([*args, "--starts", str(starts), "--start-index", "3"], env=env)
    assert beyond.exit_code == 2 and "--start-index 3" in beyond.stderr
    random_rule = _run(["render", "--out-dir", str(tmp_path / "q"), "--rule", "no-undo"], env=env)
    assert (
        random_rule.exit_code == 2 and "--rule no-undo applies to a network" in random_rule.stderr
    )


def test_starts_and_export_print_one_json_object(tmp_path: Path) -> None:
    starts = _run(
        ["starts", "--out", str(tmp_path / "s.json"), "--seed", "5", "--episodes", "2", "--json"]
    )
    assert starts.exit_code == 0, starts.output
    doc = json.loads(starts.stdout)
    assert doc["episodes"] == 2 and doc["seed"] == 5 and Path(doc["starts"]).is_file()

    from fusionrl.models import make_q_network, weights

    w = tmp_path / "w.safetensors"
    weights.save(w, make_q_network("single"), architecture="single", version=2, learner_step=7)
    out = _run(["export", "--weights", str(w), "--onnx", str(tmp_path / "w.onnx"), "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    assert (doc["architecture"], doc["version"], doc["learner_step"]) == ("single", 2, 7)
    assert doc["bytes"] == os.path.getsize(tmp_path / "w.onnx")


def test_train_json_prints_the_runs_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fusionrl.app import cluster_cli

    def fake_train(settings: Any, *, run_dir: Path, seed: int | None = None) -> int:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "summary.json").write_text(json.dumps({"run": settings.zenoh.run, "ok": 1}))
        return 0

    monkeypatch.setattr(cluster_cli, "_train_with_progress", fake_train)
    result = _run(["train", "--run", "j", "--runs-dir", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {"run": "j", "ok": 1}


def test_the_quality_preset_claims_no_duration() -> None:
    shown = _flat(_run(["train", "--help"]).output)
    assert "quality" in shown and "under an hour" not in shown
