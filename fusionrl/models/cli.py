"""CLI of the models package: ``fusion export``.

Heavy imports (torch, onnx) happen inside the commands so ``fusion --help`` stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from fusionrl.core.options import JsonOpt


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``export`` to the root app (``fusion bench learner`` lives in
    :mod:`fusionrl.learner.cli`)."""
    app.command("export")(export)


def export(
    weights: Annotated[
        Path, typer.Option("--weights", help="Weights file (safetensors, fusionrl format).")
    ],
    onnx: Annotated[Path, typer.Option("--onnx", help="Where to write the ONNX model.")],
    float_mask: Annotated[
        bool, typer.Option("--float-mask", help="Make 'present' a float32 0/1 input, not bool.")
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Export a weights file to ONNX (inputs scans, present, and prev_action for a network that
    reads the previous action; output q; dynamic batch); the action rule the weights record, if
    any, goes into the model's metadata (action_rule), as does needs_prev_action=1 where the
    network reads the previous action."""
    from fusionrl.models.export import export_onnx
    from fusionrl.models.weights import WeightsError, build, load

    try:
        loaded = load(weights)
    except WeightsError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    net = build(loaded)
    data = export_onnx(
        net,
        onnx,
        present_dtype="float" if float_mask else "bool",
        action_rule=loaded.action_rule,
    )
    if json_out:
        typer.echo(
            json.dumps(
                {
                    "onnx": str(onnx),
                    "bytes": len(data),
                    "weights": str(weights),
                    "architecture": loaded.architecture,
                    "version": loaded.version,
                    "learner_step": loaded.learner_step,
                    "action_rule": loaded.action_rule,
                }
            )
        )
        return
    rule = "none recorded" if loaded.action_rule is None else loaded.action_rule
    typer.echo(
        f"wrote {onnx} ({len(data)} bytes): {loaded.architecture}, version {loaded.version}, "
        f"learner step {loaded.learner_step}, action rule {rule}"
    )
