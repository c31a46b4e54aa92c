"""`fusion probe` and `fusion curves`: a learning probe in one process (no zenoh) and the plot
and figures of its learning curves.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.options import ConfigOpt, DeviceOpt, JsonOpt, Preset, SetOpt, value

__all__ = ["register"]

# Where fusion curves draws without --out: under runs/, not into the current folder.
DEFAULT_CURVES = Path("runs/curves/curves.png")


def probe_command(
    preset: Annotated[
        Preset | None, typer.Option("--preset", help="Settings preset (default: local).")
    ] = None,
    updates: Annotated[
        int | None, typer.Option("--updates", min=1, help="Learner updates (learner budget).")
    ] = None,
    period_updates: Annotated[
        int, typer.Option("--period-updates", min=1, help="Evaluate every N updates.")
    ] = 5_000,
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="Starts of each evaluation.")
    ] = 100,
    eval_seed: Annotated[
        int, typer.Option("--eval-seed", help="Seed the evaluation starts are drawn with.")
    ] = 101,
    seed: Annotated[int, typer.Option("--seed", help="Seed of networks, arenas, sampling.")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", help="Append each record to this JSON-lines file.")
    ] = None,
    save: Annotated[
        Path | None, typer.Option("--save", help="Write the trained weights here.")
    ] = None,
    save_every: Annotated[
        bool,
        typer.Option(
            "--save-every",
            help="Also write the weights at every record, beside --save as "
            "NAME.uUPDATE.safetensors (a curve of policies to evaluate afterwards).",
        ),
    ] = False,
    device: DeviceOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """A learning probe: train in one process (no zenoh) with an exact ratio of acting to
    learning, and print a learning-curve record every --period-updates updates."""
    from fusionrl.app.probe import ProbeResult, probe
    from fusionrl.core.options import settings_or_exit

    if save_every and save is None:
        typer.echo("error: --save-every needs --save (where the weights go)", err=True)
        raise typer.Exit(2)
    settings = settings_or_exit(
        config, {"learner": {"device": device}}, preset=value(preset) or "local", sets=set_
    )
    architecture = settings.learner.architecture

    def write(path: Path, net: Any, step: int) -> None:
        from fusionrl.models import weights

        path.parent.mkdir(parents=True, exist_ok=True)
        weights.save(path, net, architecture=architecture, version=1, learner_step=step)

    def snapshot(step: int, net: Any) -> None:
        assert save is not None
        write(save.with_name(f"{save.stem}.u{step}{save.suffix}"), net, step)

    done: list[ProbeResult] = []
    for record in probe(
        settings,
        updates=updates,
        eval_every=period_updates,
        eval_episodes=episodes,
        eval_seed=eval_seed,
        seed=seed,
        result=done,
        snapshot=snapshot if save_every else None,
    ):
        line = json.dumps(record)
        typer.echo(line)
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            with open(out, "a") as f:
                f.write(line + "\n")
    if save is not None and done:
        write(save, done[0].net, int(done[0].record.get("update", 0)))
        typer.echo(f"wrote {save}", err=True)


def curves_command(
    files: Annotated[list[Path], typer.Argument(help="Probe record files (JSON lines).")],
    out: Annotated[Path, typer.Option("--out", help="The PNG file to write.")] = DEFAULT_CURVES,
    json_out: JsonOpt = False,
) -> None:
    """Plot probe learning curves (seeds of one recipe: RECIPE__seedN.jsonl) and print each
    recipe's final figures and its updates / seconds to 25% and 50% within 10 cm and grips."""
    from fusionrl.app.curves import load_curves, plot_curves, summarize_curves

    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        typer.echo(f"error: no such file: {', '.join(missing)}", err=True)
        raise typer.Exit(2)
    curves = load_curves(files)
    table = summarize_curves(curves)
    plot_curves(curves, out)
    if json_out:
        typer.echo(json.dumps({"plot": str(out), "recipes": table}))
        return
    for row in table:
        typer.echo(
            f"{row['recipe']:<28} seeds {row['seeds']} updates {row['updates']:>7,}  within "
            f"{100 * row['within_10cm']:5.1f}%  grips {100 * row['success_rate']:5.1f}%  "
            f"median {row['median_return']:7.2f}  updates to 50% within "
            f"{row['update_to_50pct_within_10cm']}  to 50% grips "
            f"{row['update_to_50pct_success_rate']}"
        )
    typer.echo(f"wrote {out}", err=True)


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("probe")(probe_command)
    app.command("curves")(curves_command)
