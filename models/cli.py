"""CLI of the models package: ``fusion export`` and ``fusion bench learner``.

Heavy imports (torch, onnx) happen inside the commands so ``fusion --help`` stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from fusion.cli import JsonOpt


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``export`` to the root app and ``learner`` to ``fusion bench``."""
    app.command("export")(export)
    bench_app.command("learner")(bench_learner)


def export(
    weights: Annotated[Path, typer.Argument(help="Weights file (safetensors, fusionrl format).")],
    onnx: Annotated[Path, typer.Option("--onnx", help="Where to write the ONNX model.")],
    float_mask: Annotated[
        bool, typer.Option("--float-mask", help="Make 'present' a float32 0/1 input, not bool.")
    ] = False,
) -> None:
    """Export a weights file to ONNX (inputs scans, present; output q; dynamic batch)."""
    from models.export import export_onnx
    from models.weights import WeightsError, build, load

    try:
        loaded = load(weights)
    except WeightsError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    net = build(loaded)
    data = export_onnx(net, onnx, present_dtype="float" if float_mask else "bool")
    typer.echo(
        f"wrote {onnx} ({len(data)} bytes): {loaded.architecture}, version {loaded.version}, "
        f"learner step {loaded.learner_step}"
    )


def bench_learner(
    json_out: JsonOpt = False,
    arch: Annotated[
        list[str] | None, typer.Option("--arch", help="Architecture (repeatable); default all.")
    ] = None,
    threads: Annotated[int, typer.Option(help="torch intra-op threads.")] = 2,
    batch_size: Annotated[int, typer.Option(help="Minibatch size (paper: 32).")] = 32,
    device: Annotated[str, typer.Option(help="cpu, cuda or auto.")] = "cpu",
    rounds: Annotated[int, typer.Option(help="Timed rounds per figure.")] = 7,
    per_round: Annotated[int, typer.Option(help="Updates (or forwards) per round.")] = 40,
    warmup: Annotated[int, typer.Option(help="Untimed updates before timing.")] = 30,
) -> None:
    """Updates/s of the full double-DQN step and inference samples/s, per architecture."""
    from models import ARCHITECTURES

    names = tuple(arch) if arch else ARCHITECTURES
    bad = [a for a in names if a not in ARCHITECTURES]
    if bad:
        typer.echo(f"error: unknown architecture(s) {bad}; known: {ARCHITECTURES}", err=True)
        raise typer.Exit(2)
    for name, value in (
        ("threads", threads),
        ("batch-size", batch_size),
        ("rounds", rounds),
        ("per-round", per_round),
    ):
        if value < 1:
            typer.echo(f"error: --{name} must be >= 1, got {value}", err=True)
            raise typer.Exit(2)
    if device not in ("cpu", "cuda", "auto"):
        typer.echo(f"error: --device must be cpu, cuda or auto, got {device!r}", err=True)
        raise typer.Exit(2)

    from learner.bench import run_bench  # the bench times learner.rules' update

    result = run_bench(
        architectures=names,
        threads=threads,
        batch_size=batch_size,
        device=device,
        rounds=rounds,
        per_round=per_round,
        warmup=max(0, warmup),
        progress=lambda m: typer.echo(m, err=True),
    )
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"learner bench: {result['device']}, {result['threads']} threads, batch "
        f"{result['batch_size']}, load avg {result['load_avg_1m_before']} -> "
        f"{result['load_avg_1m_after']} (best of {rounds} rounds; median in brackets)"
    )
    typer.echo(
        f"{'architecture':12s} {'params':>8s} {'updates/s':>18s} {'ms/upd':>7s} "
        f"{'MFLOP':>6s} {'GFLOP/s':>7s} {'infer B=64 /s':>14s} {'infer B=256 /s':>15s}"
    )
    for name, r in result["architectures"].items():
        u = r["updates_per_s"]
        inf = r["inference_samples_per_s"]
        cols = [f"{inf[b]['best']:.0f} ({inf[b]['median']:.0f})" for b in ("64", "256") if b in inf]
        typer.echo(
            f"{name:12s} {r['parameters']:8d} {u['best']:8.0f} ({u['median']:6.0f}) "
            f"{r['ms_per_update_best']:7.2f} {r['mflop_per_update']:6.0f} "
            f"{r['gflop_per_s_best']:7.1f} " + " ".join(f"{c:>14s}" for c in cols)
        )
