"""`fusion eval`, `fusion refine`, `fusion report`: the experiments of the paper's Sec. V.

Each command is resumable in the way a long reproduction needs: ``eval --out FILE
--skip-existing`` does nothing when FILE exists, ``refine`` resumes the learner from its
checkpoint, ``report`` is rebuilt from files at any time.
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register"]

# The common options of fusion.cli, restated: importing fusion.cli here at import time breaks
# `python -m fusion.cli` (that runs the root as __main__; a second copy of it imports this
# module while it is half-initialised). Keep them identical to fusion/cli.py.
RunOpt = Annotated[str | None, typer.Option("--run", help="Run name (keys under fusion/<run>/).")]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="Endpoint to connect to (repeatable).")
]
ListenOpt = Annotated[list[str] | None, typer.Option("--listen", help="Endpoint to listen on.")]
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="TOML file with [section] tables of settings.")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]

SensorsOpt = Annotated[
    str,
    typer.Option(
        "--sensors", help="Sensors present: all, robot, robot+corner1 or robot+corner2 (Fig. 5)."
    ),
]


def eval_command(
    policy: Annotated[str, typer.Argument(help="A weights file (safetensors), or 'random'.")],
    sensors: SensorsOpt = "all",
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="The first N configurations (all).")
    ] = None,
    configs: Annotated[
        Path | None,
        typer.Option("--configs", help="Start configurations (default: the shipped 100)."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the random policy.")] = 0,
    label: Annotated[
        str | None, typer.Option("--label", help="Model name in the report (file stem).")
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Write the full record here.")] = None,
    skip_existing: Annotated[
        bool, typer.Option("--skip-existing", help="Do nothing when --out exists.")
    ] = False,
    device: Annotated[str, typer.Option("--device", help="torch device.")] = "cpu",
    json_out: JsonOpt = False,
) -> None:
    """Run a policy greedily from the fixed start configurations (Sec. V-B)."""
    from actors.evaluation import EvalError, evaluate, load_configs

    if out is not None and skip_existing and out.exists():
        typer.echo(f"{out} exists: skipped", err=True)
        if json_out:
            typer.echo(out.read_text().strip())
        return
    try:
        cfgs = load_configs(configs)
        if episodes is not None:
            if episodes > len(cfgs):
                raise EvalError(
                    f"--episodes {episodes} exceeds the {len(cfgs)} configurations of "
                    f"{configs or 'the shipped file'}"
                )
            cfgs = cfgs[:episodes]
        result = evaluate(policy, configs=cfgs, sensors=sensors, seed=seed, device=device)
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    result.meta["model"] = label or ("random" if policy == "random" else Path(policy).stem)
    result.meta["command"] = "fusion eval " + " ".join(shlex.quote(a) for a in _argv_tail("eval"))
    record = result.to_dict()
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(record) + "\n")
        tmp.replace(out)  # atomic: a stopped reproduction never leaves half a record
    if json_out:
        typer.echo(json.dumps(record))
    else:
        _print_summary(record)
        if out is not None:
            typer.echo(f"wrote {out}", err=True)


def _argv_tail(command: str) -> list[str]:
    """The arguments after the subcommand's name, for the record's reproduce line."""
    argv = sys.argv[1:]
    return argv[argv.index(command) + 1 :] if command in argv else argv


def _print_summary(record: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    s = record["summary"]
    table = Table(title=f"{record['model']} · sensors {record['sensors']}")
    for col in ("episodes", "median return", "IQR", "mean return", "success", "within 10 cm"):
        table.add_column(col, justify="right")
    table.add_row(
        f"{int(s['episodes'])}",
        f"{s['median_return']:.2f}",
        f"{s['iqr_return']:.2f}",
        f"{s['mean_return']:.2f}",
        f"{100 * s['success_rate']:.0f}%",
        f"{100 * s['within_10cm']:.0f}%",
    )
    Console().print(table)


def report_command(
    evals: Annotated[Path, typer.Option("--evals", help="Folder of `fusion eval --out` records.")],
    runs: Annotated[
        Path | None, typer.Option("--runs", help="Folder of training runs (Fig. 3).")
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Where the page and figures go.")] = Path(
        "docs"
    ),
    name: Annotated[str, typer.Option("--name", help="File name of the page.")] = "results.md",
    json_out: JsonOpt = False,
) -> None:
    """Draw Figures 3-6 and write the results table and the claims check as markdown."""
    from actors.evaluation import EvalError
    from learner.report import write_report

    if not evals.is_dir():
        typer.echo(f"error: --evals {evals} is not a folder", err=True)
        raise typer.Exit(2)
    try:
        written = write_report(evals, runs, out, name=name)
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if json_out:
        typer.echo(json.dumps(written))
    else:
        typer.echo(f"wrote {written['markdown']} and {len(written['figures'])} figures")


def refine_command(
    teacher: Annotated[Path, typer.Option("--teacher", help="Trained late-acc weights file.")],
    out: Annotated[
        Path, typer.Option("--out", help="Where the refined acc-dp weights are copied.")
    ] = Path("results/acc-dp.safetensors"),
    updates: Annotated[
        int | None, typer.Option("--updates", min=1, help="Minibatches (paper: 1M).")
    ] = None,
    actors: Annotated[int | None, typer.Option("--actors", min=0, help="Actor processes.")] = None,
    run: RunOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Eq. 3: refine acc-dp from a late-acc teacher on the teacher's own experience."""
    _run_refine(
        teacher=teacher,
        out=out,
        updates=updates,
        actors=actors,
        run=run,
        connect=connect,
        listen=listen,
        config=config,
        json_out=json_out,
    )


def _run_refine(**kw: Any) -> None:
    typer.echo("error: refine is not wired yet", err=True)
    raise typer.Exit(2)


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("eval")(eval_command)
    app.command("report")(report_command)
    app.command("refine")(refine_command)
