"""The `fusion` command's vocabulary (docs/cli.md), read from typer's own model of every
subcommand: one name per idea and one idea per name, no two options a letter apart, times with
their unit, choices that list their values, ``--set`` wherever settings are read, ``--device``
wherever a network runs, the old names as warned aliases, ``--version``."""

from __future__ import annotations

import re
from collections.abc import Iterator
from enum import Enum
from types import UnionType
from typing import Any, Literal, Union, get_args, get_origin

import pytest
import typer
from typer.core import TyperArgument, TyperGroup, TyperOption
from typer.testing import CliRunner

from fusionrl.app.aliases import POSITIONAL, RENAMED, rewrite
from fusionrl.app.cli import app

# One idea, one name: every other spelling here fails wherever it appears.
IDEAS = {
    "budget (minibatches)": ("--updates", ("--total-updates", "--num-updates", "--budget")),
    "arenas per actor (K)": ("--envs", ("--num-envs", "--k", "--arenas")),
    "weights file": ("--weights", ("--policy-file", "--model", "--weights-file")),
    "episodes": ("--episodes", ("--eval-episodes", "--num-episodes", "--n-episodes")),
    "where a network runs": ("--device", ("--torch-device", "--cuda")),
    "network": ("--architecture", ("--arch", "--network", "--net", "--models", "--model")),
    "the network of --against": ("--against-architecture", ("--against-model",)),
    "a file of start configurations": ("--starts", ("--configs", "--starts-file")),
    "a wait that fails when exceeded": ("--timeout-s", ("--timeout",)),
    "the wall-clock budget of a run": ("--wall-limit-s", ("--wall-limit",)),
    "how long it runs": ("--duration-s", ("--stop-after-s", "--seconds", "--sample-s")),
    "an output folder": ("--out-dir", ("--output-dir", "--outdir", "--output")),
}
# The same name with two types across commands, each pair with its reason: anything else that
# differs is one name for two ideas (--seeds: a list in sweep, a count in crosscheck, before).
SAME_IDEA_OTHER_TYPE = {
    "--weights": "eval's policy is a weights file or random, scripted, a results folder (str)",
    "--sensors": "eval takes each besides the four sets",
    "--architecture": "sweep takes all besides the seven networks",
}
# Option names a letter apart on one command, each with its reason.
A_LETTER_APART: dict[frozenset[str], str] = {}
# A numeric option whose name says time must end with its unit.
TIME_WORDS = (
    "timeout",
    "period",
    "wall",
    "limit",
    "seconds",
    "tick",
    "wait",
    "age",
    "every",
    "interval",
    "duration",
    "delay",
    "jitter",
    "days",
)
UNITS = ("s", "ms", "updates", "days")
# What runs a network (train, refine, probe, eval, learner) takes --device.
NETWORK_COMMANDS = (("train",), ("refine",), ("probe",), ("eval",), ("learner",))


def commands() -> Iterator[tuple[tuple[str, ...], Any]]:
    def walk(cmd: Any, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], Any]]:
        if path:
            yield path, cmd
        if isinstance(cmd, TyperGroup):
            for name, sub in cmd.commands.items():
                yield from walk(sub, (*path, name))

    yield from walk(typer.main.get_command(app), ())


def options(cmd: Any) -> list[TyperOption]:
    return [p for p in cmd.params if isinstance(p, TyperOption)]


def names(cmd: Any) -> set[str]:
    return {n for p in options(cmd) for n in (*p.opts, *p.secondary_opts)}


def _distance(a: str, b: str) -> int:
    """Levenshtein distance."""
    row = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
    return row[-1]


def _kind(p: TyperOption) -> str:
    """What an option takes: a flag, a number, a path, a string, or one of a list of choices
    (repeatable or not, Optional or not: the same idea)."""
    t = p.type_descriptor.annotation
    if get_origin(t) in (Union, UnionType):
        args = [a for a in get_args(t) if a is not type(None)]
        t = args[0] if len(args) == 1 else t
    if get_origin(t) is list:
        t = get_args(t)[0]
    if get_origin(t) is Literal or (isinstance(t, type) and issubclass(t, Enum)):
        return "choice of " + ",".join(sorted(_choices(t)))
    return getattr(t, "__name__", str(t))


def _choices(t: Any) -> list[str]:
    return [str(v.value) for v in t] if isinstance(t, type) else [str(v) for v in get_args(t)]


def test_one_name_has_one_meaning_across_the_subcommands() -> None:
    kinds: dict[str, dict[str, list[str]]] = {}
    for path, cmd in commands():
        for p in options(cmd):
            for o in p.opts:
                kinds.setdefault(o, {}).setdefault(_kind(p), []).append(" ".join(path))
    clashes = [
        f"{name}: " + "; ".join(f"{k} in {', '.join(where)}" for k, where in by_kind.items())
        for name, by_kind in kinds.items()
        if len(by_kind) > 1 and name not in SAME_IDEA_OTHER_TYPE
    ]
    assert not clashes, "\n".join(clashes)
    # each whitelisted name still has two kinds (else its reason is stale)
    assert all(len(kinds[name]) > 1 for name in SAME_IDEA_OTHER_TYPE), SAME_IDEA_OTHER_TYPE


def test_no_two_options_of_a_command_are_a_letter_apart() -> None:
    close = [
        f"fusion {' '.join(path)}: {a} and {b}"
        for path, cmd in commands()
        for a in sorted(names(cmd))
        for b in sorted(names(cmd))
        if a < b and _distance(a, b) == 1 and frozenset((a, b)) not in A_LETTER_APART
    ]
    assert not close, close


def test_a_letter_apart_is_what_the_check_catches() -> None:
    assert _distance("--config", "--configs") == 1 and _distance("--seed", "--seeds") == 1
    assert _distance("--out", "--out-dir") > 1


def test_out_is_a_file_and_out_dir_a_folder() -> None:
    bad = []
    for path, cmd in commands():
        for p in options(cmd):
            words = (p.help or "").lower()
            if "--out" in p.opts and re.search(r"\b(folder|directory)\b", words.split("(")[0]):
                bad.append(f"fusion {' '.join(path)} --out: {p.help}")
            if "--out-dir" in p.opts and _kind(p) != "Path":
                bad.append(f"fusion {' '.join(path)} --out-dir: {_kind(p)}")
    assert not bad, bad


# Options whose value is one of a fixed list: help lists them, completion offers them.
CHOICE_OPTIONS = ("--architecture", "--preset", "--sensors", "--device", "--wire", "--backend")
CHOICE_OPTIONS += ("--rule", "--deadline", "--plant-input", "--sensor", "--policy", "--mode")


def test_every_choice_option_lists_its_choices() -> None:
    plain = [
        f"fusion {' '.join(path)} {o}: {_kind(p)}"
        for path, cmd in commands()
        for p in options(cmd)
        for o in p.opts
        if o in CHOICE_OPTIONS and not _kind(p).startswith("choice of ")
    ]
    assert not plain, plain


def test_the_architectures_are_the_models_registry() -> None:
    from fusionrl.core.options import Architecture, ArchitectureOrAll
    from fusionrl.models.networks import _REGISTRY

    assert [a.value for a in Architecture] == list(_REGISTRY)
    assert [a.value for a in ArchitectureOrAll] == [*_REGISTRY, "all"]


def test_the_robot_choices_are_the_robot_configs() -> None:
    from fusionrl.core.spec import SENSORS
    from fusionrl.robot import cli as robot_cli
    from fusionrl.robot.config import RobotConfig

    for field, choice in (
        ("deadline", robot_cli.DeadlineChoice),
        ("wire", robot_cli.WireChoice),
        ("plant_input", robot_cli.PlantInputChoice),
    ):
        assert get_args(choice) == get_args(RobotConfig.model_fields[field].annotation), field
    assert get_args(robot_cli.SensorChoice) == SENSORS


def test_every_idea_has_one_name_across_the_subcommands() -> None:
    found = []
    for path, cmd in commands():
        for idea, (name, others) in IDEAS.items():
            found += [
                f"fusion {' '.join(path)} {o} (the {idea} is {name})"
                for o in others
                if o in names(cmd)
            ]
    assert not found, "\n".join(found)


def test_no_weights_or_policy_file_is_positional() -> None:
    positional = [
        f"fusion {' '.join(path)} {p.name}"
        for path, cmd in commands()
        for p in cmd.params
        if isinstance(p, TyperArgument) and p.name in ("weights", "policy", "teacher")
    ]
    assert not positional


def test_every_time_option_names_its_unit() -> None:
    bad = []
    for path, cmd in commands():
        for p in options(cmd):
            if p.is_flag or p.type_descriptor is None:
                continue
            numeric = p.type_descriptor.annotation in (int, float, int | None, float | None)
            for opt in p.opts:
                words = opt.removeprefix("--").split("-")
                if numeric and any(w in TIME_WORDS for w in words) and words[-1] not in UNITS:
                    bad.append(f"fusion {' '.join(path)} {opt}")
    assert not bad, bad


def test_set_wherever_settings_are_read_and_device_wherever_a_network_runs() -> None:
    cmds = dict(commands())
    no_set = [
        " ".join(p) for p, c in cmds.items() if "--config" in names(c) and "--set" not in names(c)
    ]
    assert not no_set
    assert [p for p in NETWORK_COMMANDS if "--device" not in names(cmds[p])] == []


def test_every_option_says_what_it_does() -> None:
    silent = [
        f"fusion {' '.join(path)} {p.opts[0]}"
        for path, cmd in commands()
        for p in options(cmd)
        if not (p.help or "").strip()
    ]
    assert not silent
    # rich reads [word] as markup and drops it from the help: "TOML file with  tables"
    swallowed = [
        f"fusion {' '.join(path)} {p.opts[0]}"
        for path, cmd in commands()
        for p in options(cmd)
        if re.search(r"\[[a-z/]", p.help or "")
    ]
    assert not swallowed


def test_every_old_name_maps_to_a_name_the_command_has() -> None:
    cmds = dict(commands())
    for path, renames in RENAMED.items():
        assert set(renames.values()) <= names(cmds[path]), path
        assert not set(renames) & names(cmds[path]), path
    for path, opt in POSITIONAL.items():
        assert opt in names(cmds[path]), path


def test_an_old_name_is_rewritten_with_a_warning() -> None:
    cmd = dict(commands())[("train",)]
    args, warnings = rewrite(("train",), ["--wall-limit=5", "--updates", "10"], cmd)
    assert args == ["--wall-limit-s=5", "--updates", "10"]
    assert warnings == ["--wall-limit is deprecated, use --wall-limit-s (fusion train)"]
    cmd = dict(commands())[("export",)]
    args, warnings = rewrite(("export",), ["--onnx", "out.onnx", "w.safetensors"], cmd)
    assert args == ["--onnx", "out.onnx", "--weights", "w.safetensors"]
    assert "positional 'w.safetensors' is deprecated" in warnings[0]


def test_the_old_names_still_run_and_warn_on_stderr(tmp_path: Any) -> None:
    result = CliRunner().invoke(
        app, ["learner", "--total-updates", "0", "--set", "learner.gamma=2"]
    )  # gamma 2 fails validation before anything starts: the alias was accepted
    assert result.exit_code == 2, result.output
    assert "--total-updates is deprecated, use --updates" in result.stderr
    assert "learner.gamma" in result.stderr
    result = CliRunner().invoke(app, ["export", str(tmp_path / "none.safetensors"), "--onnx", "x"])
    assert "deprecated, use --weights" in result.stderr
    assert "No such option" not in result.stderr and "Missing option" not in result.stderr


def test_version() -> None:
    import importlib.metadata

    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"fusionrl {importlib.metadata.version('fusionrl')}"


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("learner.gama=0.9", r"learner\.gama: Extra inputs are not permitted"),
        ("learner.gamma=high", r"learner\.gamma: .*got 'high'"),
        ("lerner.gamma=0.9", r"lerner: Extra inputs are not permitted"),
        ("learner.gamma", r"--set 'learner\.gamma': expected SECTION\.FIELD=VALUE"),
        ("gamma=0.9", r"--set 'gamma=0\.9': expected SECTION\.FIELD=VALUE"),
    ],
)
def test_a_bad_set_fails_at_start_naming_it(item: str, message: str) -> None:
    result = CliRunner().invoke(app, ["monitor", "--once", "--set", item])
    assert result.exit_code == 2
    assert re.search(message, result.stderr), result.stderr


def test_set_lays_a_field_over_the_file_and_under_the_commands_own_options(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fusionrl.core.options import settings_or_exit

    cfg = tmp_path / "c.toml"
    cfg.write_text("[learner]\ngamma = 0.9\nbatch_size = 16\n[robot]\ntick_s = 0.2\n")
    monkeypatch.setenv("FUSION_LEARNER__LR", "0.001")
    s = settings_or_exit(
        cfg,
        {"learner": {"batch_size": 64, "architecture": None}},
        sets=[
            "learner.gamma=0.97",
            "learner.batch_size=8",
            "learner.lr=0.002",
            "replay.sampling=prioritized",
            'zenoh.connect=["tcp/10.0.0.1:7447"]',
        ],
    )
    assert s.learner.gamma == 0.97  # --set over the file
    assert s.learner.lr == 0.002  # --set over the environment
    assert s.learner.batch_size == 64  # the command's own option over --set
    assert s.replay.sampling == "prioritized"
    assert s.zenoh.connect == ("tcp/10.0.0.1:7447",)
    assert s.robot == {"tick_s": 0.2}


def test_ctrl_c_ends_any_command_with_130(monkeypatch: pytest.MonkeyPatch) -> None:
    import fusionrl.evaluation

    def interrupted(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(fusionrl.evaluation, "load_configs", interrupted)
    result = CliRunner().invoke(app, ["eval", "--weights", "random", "--no-references"])
    assert result.exit_code == 130
    assert result.stderr == "interrupted\n"


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/10.0.0.2:7447", "udp/127.0.0.1:1"])
def test_train_refuses_a_listen_address_it_would_replace(endpoint: str) -> None:
    result = CliRunner().invoke(app, ["train", "--listen", endpoint])
    assert result.exit_code == 2
    assert "the local router listens on loopback only" in result.stderr
