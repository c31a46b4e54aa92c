"""The `fusion` command: the CLI root. Each role's package adds its commands with ``register``.

Three hops to the flow: console script -> this module -> the role's ``cli.py`` -> ``run_*()``.
Heavy imports (torch, pybullet) happen inside commands, so ``fusion --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from fusion.config import ConfigError, Settings, load_settings

if __name__ == "__main__":
    # `python -m fusion.cli` runs this file as __main__; role modules import `fusion.cli` for the
    # shared options, which would otherwise load a second copy of this module (and its app).
    sys.modules.setdefault("fusion.cli", sys.modules[__name__])

app = typer.Typer(
    name="fusion",
    help="fusionrl: sensor-fusion deep RL over Eclipse Zenoh (Bohez et al., IROS 2017).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Benchmarks: print figures (--json: one JSON object on stdout).")
app.add_typer(bench_app, name="bench")

# The options every role's command takes (DESIGN.md, "Common CLI options").
RunOpt = Annotated[str | None, typer.Option("--run", help="Run name (keys under fusion/<run>/).")]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="Endpoint to connect to (repeatable).")
]
ListenOpt = Annotated[list[str] | None, typer.Option("--listen", help="Endpoint to listen on.")]
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="TOML file with [section] tables of settings.")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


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


@app.command()
def router(
    run: RunOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Run a zenoh router (mode router) in this process until SIGTERM or Ctrl-C."""
    from fusion.router import run_router

    settings = settings_or_exit(config, {"zenoh": zenoh_overrides(run, connect, listen)})
    try:
        run_router(settings.zenoh)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc


def _register_roles() -> None:
    import importlib

    for name in (
        "actors.cli",
        "actors.actor_cli",
        "models.cli",
        "replay.cli",
        "learner.cli",
        "fusion.cluster_cli",
        "fusion.deploy_cli",
        "fusion.experiments_cli",
    ):
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(app, bench_app)


_register_roles()


def main() -> None:
    app(prog_name="fusion")


if __name__ == "__main__":  # pragma: no cover
    main()
