"""`fusion report` and `fusion compare`: the results page (Figures 3-6, the table, the claims
check) and the paired comparison of two recipes, both rebuilt from the record files at any time.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from fusionrl.core.options import Architecture, JsonOpt, SensorSet, value

__all__ = ["register"]


# Where fusion report writes without --out-dir: under runs/, never over the committed docs/.
DEFAULT_REPORT_DIR = Path("runs/report")


def report_command(
    evals: Annotated[
        Path, typer.Option("--evals", help="Folder of evaluation records (fusion eval --out-dir).")
    ],
    runs: Annotated[
        Path | None, typer.Option("--runs", help="Folder of training runs (Fig. 3).")
    ] = None,
    out: Annotated[
        Path,
        typer.Option(
            "--out-dir",
            help="Folder of the page and its figures (to regenerate docs/results.md, give "
            "--out-dir docs).",
        ),
    ] = DEFAULT_REPORT_DIR,
    name: Annotated[str, typer.Option("--name", help="File name of the page.")] = "results.md",
    configs: Annotated[
        Path | None,
        typer.Option(
            "--starts",
            help="The starts the records ran on, for the references and strata (default: a "
            "starts.json beside --evals, else the shipped 100; the records' digest decides).",
        ),
    ] = None,
    export_from: Annotated[
        Path | None,
        typer.Option(
            "--export-from",
            help="First copy every finished run under this folder (full run folders) into "
            "--runs, keeping only its summary, config and scalars (small, to commit).",
        ),
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Draw Figures 3-6 and write the results table and the claims check as markdown."""
    from fusionrl.app.report import export_run, write_report
    from fusionrl.core.summary import SUMMARY_FILE
    from fusionrl.evaluation import EvalError

    if not evals.is_dir():
        typer.echo(f"error: --evals {evals} is not a folder", err=True)
        raise typer.Exit(2)
    if export_from is not None:
        if runs is None or not export_from.is_dir():
            typer.echo("error: --export-from needs a folder of runs and --runs", err=True)
            raise typer.Exit(2)
        for run in sorted(p for p in export_from.iterdir() if (p / SUMMARY_FILE).is_file()):
            typer.echo(f"exported {export_run(run, runs)}", err=True)
    try:
        written = write_report(evals, runs, out, name=name, configs=configs)
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if json_out:
        typer.echo(json.dumps(written))
    else:
        typer.echo(f"wrote {written['markdown']} and {len(written['figures'])} figures")


def _evals_folder(path: Path, option: str) -> Path:
    """A sweep's results folder (its ``evals/``) or a folder of records itself."""
    folder = path / "evals" if (path / "evals").is_dir() else path
    if not folder.is_dir():
        typer.echo(f"error: {option} {path}: not a folder of evaluation records", err=True)
        raise typer.Exit(2)
    return folder


def compare_command(
    base: Annotated[
        Path,
        typer.Option(
            "--base", help="Results folder of the recipe compared against (or its evals/)."
        ),
    ],
    against: Annotated[
        Path,
        typer.Option(
            "--against", help="Results folder of the recipe with the lever (or its evals/)."
        ),
    ],
    model: Annotated[
        Architecture,
        typer.Option("--architecture", help="The Table I model both folders trained."),
    ] = "late-acc",
    sensors: Annotated[
        SensorSet, typer.Option("--sensors", help="Sensor set of the records.")
    ] = "all",
    against_model: Annotated[
        str | None,
        typer.Option(
            "--against-architecture",
            help="The row name in --against where it is not --architecture's: ARCHITECTURE+RULE, "
            "the same network acting under another action rule (fusion eval --rule).",
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Also write the table to this markdown file.")
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Two recipes of one model on the same starts: grips, within 10 cm, median and IQM return,
    loops and collisions of each, and the paired difference with a 95% interval (a bootstrap
    over each recipe's seeds and the shared starts, stratified as the report's), with a verdict
    (better, worse, undecided) that only an interval clear of zero decides."""
    from fusionrl.app.report.compare import compare, comparison_table
    from fusionrl.app.report.load import load_eval_seeds
    from fusionrl.app.report.page import find_starts
    from fusionrl.app.report.strata import start_strata
    from fusionrl.evaluation import EvalError

    model, sensors = value(model), value(sensors)
    folders = {
        "--base": _evals_folder(base, "--base"),
        "--against": _evals_folder(against, "--against"),
    }
    try:
        loaded = {opt: load_eval_seeds(folder) for opt, folder in folders.items()}
        rows = {"--base": model, "--against": against_model or model}
        for opt, seeds in loaded.items():
            if (rows[opt], sensors) not in seeds:
                have = sorted({f"{m} ({s})" for m, s in seeds})
                typer.echo(
                    f"error: {opt} {folders[opt]}: no records of {rows[opt]} ({sensors}); "
                    f"it has {', '.join(have) or 'none'}",
                    err=True,
                )
                raise typer.Exit(2)
        pair = {opt: seeds[(rows[opt], sensors)] for opt, seeds in loaded.items()}
        found = find_starts({(model, sensors): pair["--base"]}, None, folders["--base"])
        strata = start_strata(found[0]) if found is not None else None
        result = compare(
            pair["--base"], pair["--against"], model=model, sensors=sensors, strata=strata
        )
    except EvalError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    names = (str(base), str(against))
    table = comparison_table(result, *names)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(table)
    if json_out:
        typer.echo(
            json.dumps(
                {
                    **result.to_dict(),
                    "base": names[0],
                    "against": names[1],
                    "stratified": strata is not None,
                }
            )
        )
    else:
        typer.echo(table, nl=False)
        if strata is None:
            typer.echo("(starts not found beside the records: the bootstrap is not stratified)")


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("report")(report_command)
    app.command("compare")(compare_command)
