"""`fusion sweep`: models x seeds trained, evaluated and exported into one results folder
(:mod:`fusionrl.app.sweep`), resumable by running the same command again."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.options import ArchitectureOrAll, ConfigOpt, JsonOpt, Preset, SetOpt, value

__all__ = ["register"]

# Where the results go without --out-dir: under runs/, never into the committed results/.
DEFAULT_RESULTS = Path("runs/results/sweep")


def sweep_command(
    models: Annotated[
        list[ArchitectureOrAll] | None,
        typer.Option(
            "--architecture",
            help="A network of Table I or a variant (repeatable), or all (Table I's seven, "
            "the default). acc-dp is refined from the late-acc of the same seed (added when not "
            "listed).",
        ),
    ] = None,
    seeds: Annotated[
        str, typer.Option("--seeds", help="Run seeds: N, A-B or a comma-separated list.")
    ] = "0-4",
    preset: Annotated[
        Preset, typer.Option("--preset", help="Base settings of every run (fusion train --preset).")
    ] = "local",
    updates: Annotated[
        int | None,
        typer.Option("--updates", min=1, help="Learner budget of each DQN run (the preset's)."),
    ] = None,
    refine_updates: Annotated[
        int | None,
        typer.Option(
            "--refine-updates", min=1, help="Minibatches of each acc-dp refinement (--updates)."
        ),
    ] = None,
    refine_samples: Annotated[
        int | None,
        typer.Option("--refine-samples", min=1, help="Experience pool of each refinement."),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option("--episodes", min=1, help="Evaluate on the first N shipped starts (all)."),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs", min=1, help="Runs at a time (default: the usable cores / 2, at least 1)."
        ),
    ] = None,
    wall_limit: Annotated[
        float,
        typer.Option(
            "--wall-limit-s", min=1.0, help="Wall limit of each run, s (the budget ends it)."
        ),
    ] = 86_400.0,
    stop_after_s: Annotated[
        float | None,
        typer.Option(
            "--duration-s",
            min=0.0,
            help="How long this sitting runs: no new job starts after this many seconds (those "
            "running finish); the same command later does the rest.",
        ),
    ] = None,
    configs: Annotated[
        Path | None,
        typer.Option(
            "--starts",
            help="JSON file of the start configurations of every evaluation (default: the "
            "shipped 100), kept as OUT/starts.json; fusion starts draws a fresh set.",
        ),
    ] = None,
    out: Annotated[
        Path,
        typer.Option(
            "--out-dir",
            help="Results folder: runs/, evals/, sweep.json (small, to commit: give a folder "
            "under results/).",
        ),
    ] = DEFAULT_RESULTS,
    work: Annotated[
        Path | None,
        typer.Option(
            "--work", help="Full run folders (default: runs/sweep/<the name of --out-dir>)."
        ),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Print each job's state and command; run nothing.")
    ] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Train every model x seed (`fusion train --seed N`; acc-dp `fusion refine --seed N` from
    that seed's late-acc), evaluate each on the four sensor sets, and keep its summary, scalars
    and evaluations under --out-dir, as many runs at a time as --jobs. A job already complete
    there is skipped and an unfinished run resumes from its checkpoint: run the same command
    again after an interruption. Then: fusion report --evals OUT/evals --runs OUT/runs
    --out-dir DIR."""
    import json

    from fusionrl.app.sweep import (
        SweepError,
        SweepPlan,
        check_recipe,
        check_starts,
        default_jobs,
        parse_models,
        parse_seeds,
        plan_jobs,
        planned_state,
        train_argv,
    )
    from fusionrl.core.config.presets import PRESETS
    from fusionrl.core.options import settings_or_exit

    preset = value(preset)
    names = [value(m) for m in models or ["all"]]
    try:
        if preset not in PRESETS:
            raise SweepError(f"--preset {preset!r}: known: {', '.join(PRESETS)}")
        if config is not None and not config.is_file():
            raise SweepError(f"--config {config}: no such file")
        settings_or_exit(config, preset=preset, sets=set_)  # a bad --set fails here, not per job
        plan = SweepPlan(
            models=tuple(parse_models(",".join(names))),
            seeds=tuple(parse_seeds(seeds)),
            out=out,
            work=work if work is not None else Path("runs/sweep") / out.name,
            preset=preset,
            updates=updates,
            refine_updates=refine_updates,
            refine_samples=refine_samples,
            episodes=episodes,
            wall_limit_s=wall_limit,
            jobs=jobs or default_jobs(),
            config=config,
            stop_after_s=stop_after_s,
            sets=tuple(set_ or ()),
            configs=configs,
        )
        check_starts(plan)
        check_recipe(plan)
    except SweepError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if dry_run:
        for job in plan_jobs(plan):
            state = planned_state(plan, job)
            typer.echo(
                f"{job.run:<18} {state:<9} "
                + (
                    " ".join(train_argv(plan, job, resume=state == "resume"))
                    if state in ("new", "resume")
                    else ""
                )
            )
        return
    typer.echo(
        f"sweep: {len(plan_jobs(plan))} runs ({', '.join(plan.models)} x seeds "
        f"{', '.join(map(str, plan.seeds))}), preset {plan.preset}, {plan.jobs} at a time; "
        f"results in {plan.out}, run folders in {plan.work}",
        err=True,
    )
    result = _run_with_progress(plan, len(plan_jobs(plan)))
    failed = [run for run, e in result["jobs"].items() if e.get("state") == "failed"]
    if json_out:
        typer.echo(json.dumps(result))
    typer.echo(
        f"next: fusion report --evals {plan.out / 'evals'} --runs {plan.out / 'runs'} "
        "--out-dir DIR",
        err=True,
    )
    if failed:
        typer.echo(f"failed (run the same command again to retry): {', '.join(failed)}", err=True)
    if result.get("stopped"):
        typer.echo("stopped: run the same command again to resume", err=True)
        raise typer.Exit(130)
    if failed:
        raise typer.Exit(1)


def _run_with_progress(plan: Any, total: int) -> dict[str, Any]:
    """:func:`fusionrl.app.sweep.run_sweep` under a rich progress bar of its jobs on stderr, its
    lines printed above the bar."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.text import Text

    from fusionrl.app.sweep import run_sweep

    progress = Progress(
        TextColumn("[bold]sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    )
    task = progress.add_task("sweep", total=total)

    def say(line: str) -> None:
        progress.console.print(Text(line))  # a line is text, not markup: "[3/10 done ...]"

    def on_done(done: int, total: int) -> None:
        progress.update(task, completed=done, total=total)

    with progress:
        return run_sweep(plan, say=say, on_done=on_done)


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("sweep")(sweep_command)
