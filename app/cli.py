"""The `fusion` command: the CLI root. Each role's ``cli.py`` and the application's command
modules add their commands with ``register(app, bench_app)``.

Three hops to the flow: console script -> this module -> a ``cli.py`` -> ``run_*()``. The shared
options live in the core (:mod:`fusion.options`), so a role's CLI never imports this module.
Heavy imports (torch, pybullet) happen inside commands, so ``fusion --help`` stays fast.
"""

from __future__ import annotations

import importlib

import typer

from fusion.options import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    RunOpt,
    settings_or_exit,
    zenoh_overrides,
)

app = typer.Typer(
    name="fusion",
    help="fusionrl: sensor-fusion deep RL over Eclipse Zenoh (Bohez et al., IROS 2017).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Benchmarks: print figures (--json: one JSON object on stdout).")
app.add_typer(bench_app, name="bench")

# Every module that adds commands, roles first, then the application's own.
COMMAND_MODULES = (
    "actors.cli",
    "models.cli",
    "replay.cli",
    "learner.cli",
    "robot.cli",
    "app.cluster_cli",
    "app.deploy_cli",
    "app.experiments_cli",
    "app.chaos",
)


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


for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app, bench_app)


def main() -> None:
    app(prog_name="fusion")


if __name__ == "__main__":  # pragma: no cover
    main()
