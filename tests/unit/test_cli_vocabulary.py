"""The `fusion` command's vocabulary (docs/cli.md), read from typer's own model of every
subcommand: one name per idea, times with their unit, ``--set`` wherever settings are read,
``--device`` wherever a network runs, the old names as warned aliases, ``--version``."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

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
    "network": ("--architecture", ("--arch", "--network", "--net")),
    "weights file": ("--weights", ("--policy-file", "--model", "--weights-file")),
    "episodes": ("--episodes", ("--eval-episodes", "--num-episodes", "--n-episodes")),
    "where a network runs": ("--device", ("--torch-device", "--cuda")),
    "a wait": ("--timeout-s", ("--timeout",)),
    "the wall-clock budget": ("--wall-limit-s", ("--wall-limit",)),
}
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
