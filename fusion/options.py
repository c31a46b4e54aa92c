"""The options every command shares (``--run``, ``--connect``, ``--listen``, ``--config``,
``--json``) and the one way a command turns them into :class:`fusion.config.Settings`.

Core: each role's ``cli.py`` and the application's commands import these; this module imports
no role. A bad value fails here, naming the field, before anything starts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from fusion.config import ConfigError, Settings, load_settings

RunOpt = Annotated[str | None, typer.Option("--run", help="Run name (keys under fusion/<run>/).")]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="Endpoint to connect to (repeatable).")
]
ListenOpt = Annotated[list[str] | None, typer.Option("--listen", help="Endpoint to listen on.")]
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="TOML file with [section] tables of settings.")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SeedOpt = Annotated[
    int | None,
    typer.Option(
        "--seed",
        min=0,
        help="Run seed: the actors', learner's, replay's and evaluator's seeds are derived from "
        "it (fusion.config.seeds); default: the settings' own.",
    ),
]


def zenoh_overrides(
    run: str | None, connect: list[str] | None, listen: list[str] | None
) -> dict[str, Any]:
    return {
        "run": run,
        "connect": tuple(connect) if connect else None,
        "listen": tuple(listen) if listen else None,
    }


def local_router_port(listen: list[str] | None) -> int | None:
    """The port of ``--listen tcp/127.0.0.1:PORT`` for a local router (None: not given)."""
    if not listen:
        return None
    port = listen[0].rsplit(":", 1)[-1]
    if not port.isdigit():
        typer.echo(f"error: --listen {listen[0]!r}: expected tcp/127.0.0.1:PORT", err=True)
        raise typer.Exit(2)
    return int(port)


def settings_or_exit(
    config: Path | None,
    overrides: dict[str, dict[str, Any]] | None = None,
    *,
    preset: str | None = None,
) -> Settings:
    """Load settings; on a bad value print which field and exit 2 before anything starts."""
    try:
        return load_settings(config, overrides, preset=preset)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
