"""The `fusion` command: the CLI root. Each role's ``cli.py`` and the application's command
modules add their commands with ``register(app, bench_app)``.

Three hops to the flow: console script -> this module -> a ``cli.py`` -> ``run_*()``. The shared
options live in the core (:mod:`fusionrl.core.options`), so a role's CLI never imports this module.
Heavy imports (torch, pybullet) happen inside commands, so ``fusion --help`` stays fast.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import re
from typing import Annotated, Any

import typer

from fusionrl.app.aliases import DeprecatedNames
from fusionrl.core.options import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    RunOpt,
    SetOpt,
    settings_or_exit,
    zenoh_overrides,
)

# The panels of `fusion --help`, in this order, and their commands in theirs: the main job first,
# the internal processes that `fusion train` and the cluster start last.
PANELS: dict[str, tuple[str, ...]] = {
    "Train and evaluate": ("train", "refine", "eval", "starts", "probe", "sweep"),
    "Results": ("report", "compare", "curves", "readout", "render", "export", "bench"),
    "Cluster": ("monitor", "scale", "deploy", "certs"),
    "Robot": ("robot",),
    "Roles": ("router", "replay", "learner", "actor", "evaluator"),
}
_ORDER = [name for names in PANELS.values() for name in names]


class FusionGroup(DeprecatedNames):
    """The root group: the old names rewritten (:class:`DeprecatedNames`), and the commands
    listed panel by panel in the order of :data:`PANELS` (a command missing from it last)."""

    def list_commands(self, ctx: Any) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: _ORDER.index(n) if n in _ORDER else len(_ORDER))


app = typer.Typer(
    name="fusion",
    cls=FusionGroup,
    rich_markup_mode="rich",  # [word] is markup: help texts write no brackets, no backticks
    help="fusionrl: sensor-fusion deep RL over Eclipse Zenoh (Bohez et al., IROS 2017). "
    "Exit codes: 0 done, 1 failed, 2 bad usage or settings, 130 interrupted (docs/cli.md).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fusionrl {importlib.metadata.version('fusionrl')}")
        raise typer.Exit(0)


@app.callback()
def fusion(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """The options of ``fusion`` itself (the help text is the Typer's)."""


bench_app = typer.Typer(help="Benchmarks: print figures (--json: one JSON object on stdout).")
app.add_typer(bench_app, name="bench")

# Every module that adds commands, roles first, then the application's own.
COMMAND_MODULES = (
    "fusionrl.actors.cli",
    "fusionrl.models.cli",
    "fusionrl.replay.cli",
    "fusionrl.learner.cli",
    "fusionrl.robot.cli",
    "fusionrl.app.cluster_cli",
    "fusionrl.app.deploy_cli",
    "fusionrl.app.probe_cli",
    "fusionrl.app.eval_cli",
    "fusionrl.app.report_cli",
    "fusionrl.app.refine_cli",
    "fusionrl.app.sweep_cli",
)


@app.command()
def router(
    run: RunOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Run a zenoh router (mode router) in this process until SIGTERM or Ctrl-C."""
    from fusionrl.core.router import run_router

    settings = settings_or_exit(config, {"zenoh": zenoh_overrides(run, connect, listen)}, sets=set_)
    try:
        run_router(settings.zenoh)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc


for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app, bench_app)


def _panel(name: str) -> str | None:
    return next((panel for panel, names in PANELS.items() if name in names), None)


def _paragraphs(callback: Any) -> list[str]:
    """A command's docstring as the paragraphs of its help, one line each (rich help keeps a
    docstring's line breaks, and they would break the lines of ``--help`` in the middle),
    without the backticks of code in a docstring and with brackets escaped (rich would read
    ``[arena]`` as markup and drop it)."""
    from rich.markup import escape

    doc = inspect.getdoc(callback) if callback is not None else None
    return [
        escape(" ".join(p.replace("`", "").split())) for p in (doc or "").split("\n\n") if p.strip()
    ]


def _unwrap(typer_app: typer.Typer) -> None:
    for info in typer_app.registered_commands:
        paragraphs = _paragraphs(info.callback)
        if paragraphs and info.help is None:
            info.help = "\n\n".join(paragraphs)
            info.short_help = info.short_help or paragraphs[0]
    for group in typer_app.registered_groups:
        if group.typer_instance is not None:
            _unwrap(group.typer_instance)


_unwrap(app)
for _info in app.registered_commands:
    _info.rich_help_panel = _panel(_info.name or getattr(_info.callback, "__name__", ""))
for _group in app.registered_groups:
    _group.rich_help_panel = _panel(_group.name or "")


# What a failed zenoh.open() most often means, and the settings that decide it.
ZENOH_OPEN_HINT = (
    "no router answered: check that it runs and the endpoint (zenoh.connect, --connect); "
    "under a secured router also zenoh.user, zenoh.password (FUSION_ZENOH__USER, "
    "FUSION_ZENOH__PASSWORD) and the TLS files (zenoh.tls_*); zenoh.open_timeout_s is how "
    "long it tried"
)


def zenoh_error_message(exc: BaseException) -> str:
    """zenoh's error in one line, without the Rust source location it ends with."""
    text = re.sub(r"\s+at\s+\S+\.rs:\d+\.?\s*$", "", str(exc).strip())
    hint = f"\n{ZENOH_OPEN_HINT}" if "connect" in text.lower() else ""
    return f"error: zenoh: {text}{hint}"


def main() -> None:
    """Run the CLI; a zenoh error that reaches the top (a router that cannot be reached, a
    refused login) ends the command with one clear message and exit code 2, not a traceback."""
    try:
        app(prog_name="fusion")
    except Exception as exc:
        import zenoh

        if not isinstance(exc, zenoh.ZError):
            raise
        typer.echo(zenoh_error_message(exc), err=True)
        raise SystemExit(2) from None


if __name__ == "__main__":  # pragma: no cover
    main()
