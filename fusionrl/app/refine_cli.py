"""`fusion refine`: Eq. 3, acc-dp refined from a late-acc teacher (Sec. V-C) on the training
machinery; a stopped run continues from the learner's checkpoint with ``--resume``.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.options import (
    ConfigOpt,
    ConnectOpt,
    DeviceOpt,
    JsonOpt,
    ListenOpt,
    Preset,
    RunOpt,
    SeedOpt,
    SetOpt,
    local_router_port,
    value,
)

__all__ = ["register"]

EvaluateOpt = Annotated[
    bool | None,
    typer.Option(
        "--eval/--no-eval",
        help="When the run ends, evaluate its policy greedily on the 100 shipped starts beside "
        "the references (standing still, random actions, the scripted controller) into "
        "summary.json.",
    ),
]


# Where the refined weights go without --out: under runs/, never over the committed results/.
DEFAULT_REFINED = Path("runs/refine/acc-dp.safetensors")


class RefineData(StrEnum):
    """Who fills the refinement pool (``fusion refine --data``)."""

    teacher = "teacher"
    student = "student"


def refine_command(
    teacher: Annotated[Path, typer.Option("--teacher", help="Trained late-acc weights file.")],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="The file the refined acc-dp weights are copied to (results/acc-dp.safetensors "
            "replaces the committed ones).",
        ),
    ] = DEFAULT_REFINED,
    updates: Annotated[
        int | None, typer.Option("--updates", min=1, help="Minibatches (paper: 1M).")
    ] = None,
    samples: Annotated[
        int | None,
        typer.Option("--samples", min=1, help="Experience pool of teacher samples (paper: 5M)."),
    ] = None,
    epsilon: Annotated[
        float,
        typer.Option(
            "--epsilon", min=0.0, max=1.0, help="The acting policy's epsilon (0: greedy)."
        ),
    ] = 0.0,
    data: Annotated[
        RefineData,
        typer.Option(
            "--data",
            help="Who acts to fill the pool: teacher (the paper: the teacher's weights file, all "
            "sensors) or student (the refined weights as they learn, with corner sensors hidden "
            "per episode; the teacher still labels every state with all sensors).",
        ),
    ] = RefineData.teacher,
    hide_p: Annotated[
        float,
        typer.Option(
            "--hide-p",
            min=0.0,
            max=1.0,
            help="With --data student: the chance per episode that each corner sensor is hidden "
            "from the student (0.5, as DropPath's rate).",
        ),
    ] = 0.5,
    actors: Annotated[int | None, typer.Option("--actors", min=0, help="Actor processes.")] = None,
    envs: Annotated[int | None, typer.Option("--envs", min=1, help="Arenas per actor (K).")] = None,
    min_size: Annotated[
        int | None, typer.Option("--min-size", help="Replay size before sampling starts.")
    ] = None,
    wall_limit_s: Annotated[
        float | None,
        typer.Option("--wall-limit-s", help="Stop after this many seconds (wall clock)."),
    ] = None,
    preset: Annotated[
        Preset | None,
        typer.Option(
            "--preset", help="Base settings under the refinement recipe (default: local)."
        ),
    ] = None,
    device: DeviceOpt = None,
    runs_dir: Annotated[str | None, typer.Option("--runs-dir", help="Folder of runs.")] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue runs/<run>/ instead of archiving it.")
    ] = False,
    evaluate: EvaluateOpt = True,
    seed: SeedOpt = None,
    run: RunOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Eq. 3: refine acc-dp from a late-acc teacher (Sec. V-C).

    The same distributed run as `fusion train` (router, replay, learner, actors under the local
    supervisor), with the learner in mode refine (student acc-dp initialised from the teacher,
    DropPath 0.5 on each remote sensor, ray dropout 0.025). With --data teacher (the paper) the
    actors act with the teacher's weights file greedily; with --data student they act with the
    student's newest weights, each corner sensor hidden from it per episode with --hide-p, so
    the pool holds the states the student reaches when sensors are missing (DAgger, Ross et al.
    2011). The refined weights are copied to --out when the run ends by its budget or wall
    limit; a stopped run is continued with --resume.
    """
    from fusionrl.core.config.presets import merge_sections, refine_recipe
    from fusionrl.core.config.seeds import seed_overrides
    from fusionrl.core.options import settings_or_exit

    if connect:
        typer.echo("error: --connect: refine starts its own local router (use --listen)", err=True)
        raise typer.Exit(2)
    teacher_path = _check_teacher(teacher)
    recipe = refine_recipe(str(teacher_path), data=data.value, hide_p=hide_p, epsilon=epsilon)
    overrides = merge_sections(
        recipe,
        {
            "zenoh": {"run": run or "refine-acc-dp"},
            "learner": {"total_updates": updates, "device": device},
            "actor": {"num_envs": envs},
            "replay": {"capacity": samples, "min_size_to_sample": min_size},
            "cluster": {
                "actors": actors,
                "wall_limit_s": wall_limit_s,
                "runs_dir": runs_dir,
                "evaluate": evaluate,
            },
        },
        seed_overrides(seed),
    )
    port = local_router_port(listen)
    if port is not None:
        overrides["cluster"]["router_port"] = port
    settings = settings_or_exit(config, overrides, preset=value(preset) or "local", sets=set_)
    code = _run_refine(settings, out=out, resume=resume, json_out=json_out, seed=seed)
    raise typer.Exit(code)


def _check_teacher(teacher: Path) -> Path:
    """The teacher must be a late-acc weights file (the paper refines Late (acc), Sec. V-C)."""
    from fusionrl.models import weights

    try:
        weights.load(teacher, expect_architecture="late-acc")
    except FileNotFoundError as exc:
        typer.echo(f"error: --teacher {teacher} does not exist", err=True)
        raise typer.Exit(2) from exc
    except ValueError as exc:  # fusionrl.models.weights.WeightsError
        typer.echo(f"error: --teacher {teacher}: {exc}", err=True)
        raise typer.Exit(2) from exc
    return teacher.resolve()


def _run_refine(
    settings: Any, *, out: Path, resume: bool, json_out: bool, seed: int | None = None
) -> int:
    """The refinement run under the local supervisor; returns the exit code."""
    import time

    from rich.console import Console

    from fusionrl.app.children import ClusterError
    from fusionrl.app.cluster_cli import updates_progress
    from fusionrl.app.summary import finish_run
    from fusionrl.app.supervisor import ClusterStatus, run_local
    from fusionrl.core.summary import SUMMARY_FILE, write_summary

    console = Console(stderr=True)
    run_dir = Path(settings.cluster.runs_dir) / settings.zenoh.run
    if not resume and (run_dir / "config.toml").exists():
        moved = run_dir.with_name(f"{run_dir.name}.{time.strftime('%Y%m%dT%H%M%S')}")
        run_dir.rename(moved)  # nothing is deleted (as `fusion train` does)
        console.print(f"{run_dir} held an earlier run: moved it to {moved}")
    lc = settings.learner
    console.print(
        f"refine [bold]{lc.architecture}[/] from {lc.teacher} in {run_dir}: {lc.total_updates:,} "
        f"updates, DropPath p={lc.droppath_p}, ray dropout {lc.ray_dropout_p}, pool "
        f"{settings.replay.capacity:,} samples from {settings.cluster.actors} "
        f"{'teacher' if settings.actor.weights_path else 'student'} actors"
    )
    progress = updates_progress(console, "refine")
    task = progress.add_task("refine", total=lc.total_updates, figures="starting")

    def on_status(s: ClusterStatus) -> None:
        loss = "-" if s.loss is None else f"{s.loss:.4f}"
        progress.update(
            task,
            completed=min(s.learner_steps, s.total_updates),
            figures=f"loss {loss}  replay {s.replay_size or 0:,}",
        )

    try:
        with progress:
            result = run_local(settings, run_dir=run_dir, on_status=on_status, log=console.log)
    except ClusterError as exc:
        console.print(f"[red]error:[/] {exc}")
        return 1
    console.print(f"refinement ended ({result.reason}) after {result.wall_s:.0f} s")
    if result.reason == "interrupted":
        return 130
    summary = finish_run(settings, result, run_dir=run_dir, console=console, seed=seed)
    summary["mode"] = "refine"
    summary["teacher"] = lc.teacher
    copied = None
    if result.policy_path is not None and result.reason in ("budget", "wall-limit"):
        from fusionrl.core.fileio import atomic_write_bytes

        atomic_write_bytes(out, result.policy_path.read_bytes())
        copied = str(out)
        console.print(f"refined weights: {out}")
    summary["refined_weights"] = copied
    write_summary(run_dir / SUMMARY_FILE, summary)
    if json_out:
        typer.echo(json.dumps(summary))
    return 0 if copied else 1


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("refine")(refine_command)
