"""The old names of renamed options, still accepted with a warning (a future release drops
them).

docs/cli.md has the vocabulary the names follow. An old name is rewritten to the new one
before the command parses its arguments, with a warning on stderr; ``--help`` shows only the new
names, and the commands themselves know nothing of the old ones. An argument that became an
option (a weights file given positionally) gets its option name put in front of it, and a
comma-separated list where an option became repeatable (``--sensors all,robot``) is given as one
option per item.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import typer
from typer.core import TyperGroup, TyperOption

__all__ = ["LISTS", "POSITIONAL", "RENAMED", "DeprecatedNames", "rewrite"]

# command path -> {old option: new option}
RENAMED: dict[tuple[str, ...], dict[str, str]] = {
    ("learner",): {"--total-updates": "--updates"},
    ("actor",): {"--num-envs": "--envs"},
    ("bench", "actor"): {"--num-envs": "--envs", "--seconds": "--duration-s"},
    ("bench", "env"): {"--seconds": "--duration-s"},
    ("bench", "learner"): {"--arch": "--architecture"},
    ("evaluator",): {"--period": "--period-updates"},
    ("probe",): {"--eval-every": "--period-updates", "--eval-episodes": "--episodes"},
    ("train",): {"--wall-limit": "--wall-limit-s"},
    ("refine",): {"--wall-limit": "--wall-limit-s"},
    ("monitor",): {"--timeout": "--timeout-s"},
    ("scale", "actors"): {"--timeout": "--timeout-s"},
    # a file of start configurations is --starts (--config is the TOML settings file)
    ("eval",): {"--configs": "--starts"},
    ("report",): {"--configs": "--starts", "--out": "--out-dir"},
    ("robot",): {"--configs": "--starts"},
    ("robot", "plant"): {"--configs": "--starts"},
    # the network is --architecture; a folder is --out-dir; how long it runs, --duration-s
    ("sweep",): {
        "--configs": "--starts",
        "--models": "--architecture",
        "--out": "--out-dir",
        "--stop-after-s": "--duration-s",
    },
    ("compare",): {"--against-model": "--against-architecture"},
    ("render",): {"--out": "--out-dir"},
    ("robot", "record"): {"--out": "--out-dir"},
    ("bench", "replay"): {"--sample-s": "--duration-s"},
    # --seeds is a list of seeds (fusion sweep), --loss SENSOR=P (the robot side's links)
    ("robot", "crosscheck"): {"--seeds": "--seed-count", "--loss": "--loss-p"},
}

# command path -> options that are repeatable now and took one comma-separated value before
LISTS: dict[tuple[str, ...], frozenset[str]] = {
    ("eval",): frozenset({"--sensors"}),
    ("sweep",): frozenset({"--architecture"}),
}

# command path -> the option that a positional argument of the old form now is
POSITIONAL: dict[tuple[str, ...], str] = {
    ("eval",): "--weights",
    ("export",): "--weights",
    ("bench", "robot"): "--weights",
    ("robot", "crosscheck"): "--weights",
    ("robot", "table"): "--weights",
}


def rewrite(
    path: tuple[str, ...], args: Sequence[str], command: Any
) -> tuple[list[str], list[str]]:
    """``args`` of the command at ``path`` (``command``: its click command, to tell flags from
    options that take a value) with old names replaced; returns them and one warning per
    replacement."""
    renamed = RENAMED.get(path, {})
    lists = LISTS.get(path, frozenset())
    positional = POSITIONAL.get(path)
    takes_value = {
        opt: not (p.is_flag or p.count)
        for p in getattr(command, "params", [])
        if isinstance(p, TyperOption)
        for opt in (*p.opts, *p.secondary_opts)
    }
    out: list[str] = []
    warnings: list[str] = []
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "--":
            out += args[i:]
            break
        name, eq, value = arg.partition("=")
        if name in renamed:
            new = renamed[name]
            warnings.append(f"{name} is deprecated, use {new} (fusion {' '.join(path)})")
            arg = new + eq + value
            name = new
        i += 1
        if arg.startswith("-") and not eq and takes_value.get(name, False) and i < len(args):
            eq, value = "=", args[i]
            i += 1
        if name in lists and eq and "," in value:
            items = [v.strip() for v in value.split(",") if v.strip()]
            warnings.append(
                f"{name} {value} (comma-separated) is deprecated, repeat {name}: "
                f"{' '.join(f'{name} {v}' for v in items)} (fusion {' '.join(path)})"
            )
            for v in items:
                out += [name, v]
            continue
        if arg.startswith("-") and eq and not arg.startswith(name + "="):
            out += [name, value]  # given as two arguments: kept as two
            continue
        out.append(arg)
        if not arg.startswith("-") and positional is not None:
            warnings.append(
                f"a positional {arg!r} is deprecated, use {positional} {arg} "
                f"(fusion {' '.join(path)})"
            )
            out[-1:] = [positional, arg]
    return out, warnings


class DeprecatedNames(TyperGroup):
    """The root group: hands each command its arguments with the old names rewritten, and
    turns a Ctrl-C into exit code 130."""

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        name, top, rest = super().resolve_command(ctx, args)
        # Down the groups (bench, robot, scale, deploy) to the command that parses the rest.
        path: tuple[str, ...] = (name,) if name else ()
        cmd, depth = top, 0
        while isinstance(cmd, TyperGroup) and depth < len(rest) and rest[depth] in cmd.commands:
            cmd = cmd.commands[rest[depth]]
            path += (rest[depth],)
            depth += 1
        if path in RENAMED or path in POSITIONAL:
            tail, warnings = rewrite(path, rest[depth:], cmd)
            for w in warnings:
                typer.echo(f"warning: {w}", err=True)
            rest = rest[:depth] + tail
        return name, top, rest

    def invoke(self, ctx: Any) -> Any:
        # Ctrl-C anywhere ends with 130 (docs/cli.md, exit codes), not click's "Aborted!" and 1.
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None
