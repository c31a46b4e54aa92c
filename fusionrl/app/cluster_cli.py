"""`fusion train`, `fusion scale actors N` and `fusion monitor`: the local cluster's commands.

``fusion train`` resolves the settings (defaults < preset < TOML < env < CLI; preset ``local``
unless ``--preset`` names another), fails on a bad value before anything starts, and hands over
to :func:`fusionrl.app.supervisor.run_local`; then :func:`fusionrl.app.summary.finish_run` evaluates
and writes ``summary.json`` and the plots.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.config import Settings, ZenohConfig
from fusionrl.core.config.seeds import seed_overrides
from fusionrl.core.options import (
    Architecture,
    ConfigOpt,
    ConnectOpt,
    DeviceOpt,
    JsonOpt,
    ListenOpt,
    PresetOpt,
    RunOpt,
    SeedOpt,
    SetOpt,
    local_router_port,
    settings_or_exit,
    value,
    zenoh_overrides,
)
from fusionrl.core.summary import SUMMARY_FILE

__all__ = ["register"]

DEFAULT_PRESET = "local"


def _run_dir(settings: Settings) -> Path:
    return Path(settings.cluster.runs_dir) / settings.zenoh.run


def _connect_to_run(settings: Settings, connect: list[str] | None) -> ZenohConfig:
    """Without an explicit endpoint, reach the router of a local ``fusion train`` of this run
    through ``runs/<run>/endpoint`` (its port may have been picked free)."""
    zcfg = settings.zenoh
    if connect or zcfg.connect != ZenohConfig.model_fields["connect"].default:
        return zcfg
    endpoint_file = _run_dir(settings) / "endpoint"
    if endpoint_file.exists():
        endpoint = endpoint_file.read_text().strip()
        if endpoint:
            return zcfg.model_copy(update={"connect": (endpoint,)})
    return zcfg


def _archive(run_dir: Path) -> Path | None:
    """Move a previous run's folder aside (nothing is deleted) so a new run starts clean."""
    if not (run_dir / "config.toml").exists():
        return None
    dest = run_dir.with_name(f"{run_dir.name}.{time.strftime('%Y%m%dT%H%M%S')}")
    run_dir.rename(dest)
    return dest


def train(
    preset: PresetOpt = None,
    actors: Annotated[int | None, typer.Option("--actors", help="Actor processes.")] = None,
    updates: Annotated[
        int | None, typer.Option("--updates", help="Learner budget in minibatches.")
    ] = None,
    envs: Annotated[int | None, typer.Option("--envs", help="Arenas per actor (K).")] = None,
    min_size: Annotated[
        int | None, typer.Option("--min-size", help="Replay size before sampling starts.")
    ] = None,
    capacity: Annotated[int | None, typer.Option("--capacity", help="Replay capacity.")] = None,
    architecture: Annotated[
        Architecture | None,
        typer.Option(
            "--architecture", help="Q-network of Table I, or a variant (learner and actors)."
        ),
    ] = None,
    wall_limit_s: Annotated[
        float | None,
        typer.Option("--wall-limit-s", help="Stop training after this many seconds (wall clock)."),
    ] = None,
    device: DeviceOpt = None,
    router_port: Annotated[
        int | None, typer.Option("--router-port", help="Local router port (0: a free one).")
    ] = None,
    runs_dir: Annotated[str | None, typer.Option("--runs-dir", help="Folder of runs.")] = None,
    evaluate: Annotated[
        bool | None,
        typer.Option(
            "--eval/--no-eval",
            help="When the run ends, evaluate its policy greedily on the 100 shipped starts "
            "beside the references (standing still, random actions, the scripted controller) "
            "into summary.json.",
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue runs/<run>/ instead of archiving it.")
    ] = False,
    seed: SeedOpt = None,
    run: RunOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the run's summary as one JSON object on stdout.")
    ] = False,
) -> None:
    """Train on this machine: router, replay, learner and N actors as supervised processes."""
    from fusionrl.core.config.presets import merge_sections

    architecture = value(architecture)
    overrides: dict[str, dict[str, Any]] = {
        "zenoh": {"run": run},
        "learner": {"total_updates": updates, "architecture": architecture, "device": device},
        "actor": {"num_envs": envs, "architecture": architecture},
        "replay": {"min_size_to_sample": min_size, "capacity": capacity},
        "cluster": {
            "actors": actors,
            "wall_limit_s": wall_limit_s,
            "router_port": router_port,
            "runs_dir": runs_dir,
            "evaluate": evaluate,
        },
    }
    port = local_router_port(listen)
    if port is not None:
        overrides["cluster"]["router_port"] = port
    overrides = merge_sections(overrides, seed_overrides(seed))
    settings = settings_or_exit(
        config, overrides, preset=value(preset) or DEFAULT_PRESET, sets=set_
    )
    run_dir = _run_dir(settings)
    if not resume:
        moved = _archive(run_dir)
        if moved is not None:
            typer.echo(f"{run_dir} held an earlier run: moved it to {moved}", err=True)
    code = _train_with_progress(settings, run_dir=run_dir, seed=seed)
    summary = run_dir / SUMMARY_FILE
    if json_out and code != 1 and summary.is_file():  # summary.json, as finish_run wrote it
        typer.echo(json.dumps(json.loads(summary.read_text())))
    raise typer.Exit(code)


def updates_progress(console: Any, label: str) -> Any:
    """A rich progress bar of learner updates on ``console`` (stderr): done of the budget, the
    time spent and left, and a task's ``figures`` field."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn(f"[bold]{label}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[figures]}"),
        console=console,
        transient=False,
    )


def _train_with_progress(settings: Settings, *, run_dir: Path, seed: int | None = None) -> int:
    """run_local under a rich progress bar of learner steps, then the summary; the exit code."""
    from rich.console import Console

    from fusionrl.app.children import ClusterError
    from fusionrl.app.supervisor import ClusterStatus, run_local

    console = Console(stderr=True)
    progress = updates_progress(console, "learner")
    task = progress.add_task("train", total=settings.learner.total_updates, figures="starting")

    def on_status(s: ClusterStatus) -> None:
        progress.update(task, completed=min(s.learner_steps, s.total_updates), figures=_figures(s))

    def log(message: str) -> None:
        progress.console.print(f"[dim]{time.strftime('%H:%M:%S')}[/] {message}")

    console.print(
        f"run [bold]{settings.zenoh.run}[/] in {run_dir}: {settings.cluster.actors} "
        f"actors x {settings.actor.num_envs} arenas, {settings.learner.total_updates:,} "
        f"updates of {settings.learner.architecture}"
    )
    try:
        with progress:
            result = run_local(settings, run_dir=run_dir, on_status=on_status, log=log)
    except ClusterError as exc:
        console.print(f"[red]error:[/] {exc}")
        return 1
    console.print(
        f"training ended ({result.reason}) after {result.wall_s:.0f} s: "
        f"{result.learner_steps:,} updates, {result.env_steps:,} env steps"
    )
    from fusionrl.app.summary import finish_run

    interrupted = result.reason == "interrupted"
    # Interrupted: write what there is (summary, plot) but skip the evaluation, to exit soon.
    finish_run(
        settings, result, run_dir=run_dir, console=console, evaluate=not interrupted, seed=seed
    )
    return 130 if interrupted else 0


def _figures(s: Any) -> str:
    parts = []
    if s.updates_per_s is not None:
        parts.append(f"{s.updates_per_s:.0f} upd/s")
    if s.loss is not None:
        parts.append(f"loss {s.loss:.3f}")
    if s.avg_max_q is not None:
        parts.append(f"Q {s.avg_max_q:.2f}")
    if s.replay_size is not None:
        parts.append(f"replay {s.replay_size:,}")
    if s.env_steps_per_s is not None:
        parts.append(f"{s.env_steps_per_s:.0f} env steps/s")
    parts.append(f"actors {s.actors_running}/{s.actors_target}")
    if s.restarts:
        parts.append(f"restarts {s.restarts}")
    return "  ".join(parts)


def scale_actors(
    n: Annotated[int, typer.Argument(help="Number of actors wanted.", min=0)],
    compose: Annotated[
        bool, typer.Option("--compose", help="Scale the docker compose actor service instead.")
    ] = False,
    compose_files: Annotated[
        list[Path] | None,
        typer.Option(
            "--compose-file",
            help="With --compose: a compose file (repeatable); default: compose's own choice "
            "(COMPOSE_FILE, else docker-compose.yml and docker-compose.override.yml).",
        ),
    ] = None,
    swarm: Annotated[
        str | None,
        typer.Option(
            "--swarm",
            help="Scale the actor service of this Docker Swarm stack instead (docker service "
            "scale STACK_actor=N, on the engine DOCKER_HOST names: a manager).",
        ),
    ] = None,
    wait: Annotated[
        bool, typer.Option("--wait/--no-wait", help="Wait until that many actors run.")
    ] = True,
    timeout_s: Annotated[
        float, typer.Option("--timeout-s", help="With --wait: seconds to wait.")
    ] = 60.0,
    run: RunOpt = None,
    connect: ConnectOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Change the number of actors of a running `fusion train` (its control/actors queryable)."""
    if compose and swarm is not None:
        typer.echo("error: --compose and --swarm exclude each other", err=True)
        raise typer.Exit(2)
    if swarm is not None:
        from fusionrl.app.compose import ComposeError, run_swarm_scale

        try:
            run_swarm_scale(n, swarm, detach=not wait, timeout_s=max(timeout_s, 60.0) + 600.0)
        except (ComposeError, ValueError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from exc
        typer.echo(f"swarm: service {swarm}_actor scaled to {n}")
        return
    if compose:
        try:
            from fusionrl.app.compose import run_compose_scale
        except ModuleNotFoundError as exc:
            typer.echo(
                "error: --compose needs fusionrl.app.compose (the docker compose deployment), "
                "which is not installed in this checkout",
                err=True,
            )
            raise typer.Exit(2) from exc
        from fusionrl.app.compose import ComposeError

        try:
            run_compose_scale(n, files=compose_files or ())
        except (ComposeError, ValueError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from exc
        typer.echo(f"compose: actor service scaled to {n}")
        return
    settings = settings_or_exit(config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_)
    from fusionrl.app.control import ControlError, reached, request_actors

    zcfg = _connect_to_run(settings, connect)
    try:
        result = request_actors(zcfg, n, wait_s=timeout_s if wait else 0.0)
    except ControlError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps(result))
    else:
        typer.echo(
            f"actors: {result['running']} running, {result['alive']} joined, "
            f"target {result['target']}"
        )
    if wait and not reached(result, n):
        typer.echo(
            f"error: {n} actors not reached within --timeout-s {timeout_s} "
            f"({result['running']} running, {result['alive']} joined)",
            err=True,
        )
        raise typer.Exit(1)


def monitor(
    once: Annotated[bool, typer.Option("--once", help="Print one snapshot and exit.")] = False,
    timeout_s: Annotated[
        float,
        typer.Option("--timeout-s", help="--once: longest wait for every member's stats (s)."),
    ] = 5.0,
    run: RunOpt = None,
    connect: ConnectOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Live table of replay, learner and actors from stats/** and liveliness (any router)."""
    from fusionrl.app import monitor as mon

    settings = settings_or_exit(config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_)
    zcfg = _connect_to_run(settings, connect)
    if not once:
        mon.run_live(zcfg)
        return
    snap = mon.collect_once(zcfg, timeout_s=timeout_s)
    if as_json:
        typer.echo(json.dumps(snap))
    else:
        from rich.console import Console

        console = Console()
        if not console.is_terminal:
            console = Console(width=160)  # a pipe or file: no terminal width to fit
        console.print(mon.render(snap))


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add train, scale and monitor to the `fusion` CLI."""
    del bench_app  # no benchmark here
    app.command("train")(train)
    app.command("monitor")(monitor)
    scale_app = typer.Typer(help="Change the size of a running job.", no_args_is_help=True)
    scale_app.command("actors")(scale_actors)
    app.add_typer(scale_app, name="scale")
