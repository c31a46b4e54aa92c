"""`fusion learner`: the learner process (fusionrl/learner/learner.py, :func:`run_learner`)."""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import json
import logging
import os
from pathlib import Path
from typing import Annotated, Any, Literal

import typer

from fusionrl.core.config import LearnerConfig, Settings
from fusionrl.core.options import (
    Architecture,
    ConfigOpt,
    ConnectOpt,
    Device,
    DeviceOpt,
    JsonOpt,
    ListenOpt,
    Preset,
    RunOpt,
    SetOpt,
    settings_or_exit,
    value,
    zenoh_overrides,
)
from fusionrl.core.summary import SUMMARY_FILE, RunSummary, run_summary, write_summary

_BATCH_SIZE: int = LearnerConfig.model_fields["batch_size"].default
Optional_Architecture = Architecture | None
# fusion learner --mode: the learner config's own (fusionrl.core.config.learner)
LearnerMode = Literal["dqn", "refine"]


def learner_summary(path: Path, settings: Settings, record: dict[str, Any]) -> RunSummary:
    """Write ``summary.json`` (:mod:`fusionrl.core.summary`) at ``path`` beside the checkpoints:
    what a learner run that stopped leaves for a person or a script, from its last stats
    ``record`` (the cluster's counterpart of `fusion train`'s run summary); returns it.

    The settings are written in full except every credential (``zenoh.password`` and the like).
    """
    from fusionrl.core.spec import POLICY_FILE

    policy = path.parent / POLICY_FILE
    summary = run_summary(
        settings,
        ended_by="budget" if record.get("learner/done") else "signal",
        learner_steps=record.get("learner/learner_steps"),
        policy=policy if policy.is_file() else None,
    )
    summary["weights_version"] = record.get("learner/weights_version")
    write_summary(path, summary)
    return summary


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``fusion learner`` to the CLI root and ``learner`` to ``fusion bench``."""

    @app.command("learner")
    def learner_command(
        run: RunOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        checkpoint_dir: Annotated[
            Path | None,
            typer.Option("--checkpoint-dir", help="Checkpoints (resumes from the newest)."),
        ] = None,
        tensorboard_dir: Annotated[
            Path | None, typer.Option("--tensorboard-dir", help="TensorBoard log folder.")
        ] = None,
        updates: Annotated[
            int | None, typer.Option("--updates", help="Budget in minibatches (paper: 1.5M).")
        ] = None,
        mode: Annotated[
            LearnerMode | None,
            typer.Option("--mode", help="dqn (Eq. 2) or refine (Eq. 3, needs --teacher)."),
        ] = None,
        teacher: Annotated[
            Path | None, typer.Option("--teacher", help="Teacher weights for --mode refine.")
        ] = None,
        architecture: Annotated[
            Optional_Architecture,
            typer.Option(
                "--architecture",
                help="Q-network: Table I's, or a variant (late-acc-prev, single-prev).",
            ),
        ] = None,
        device: DeviceOpt = None,
        ident: Annotated[
            str, typer.Option("--id", help="Id in stats/ and alive/ keys.")
        ] = "learner",
    ) -> None:
        """Sample from the replay, update the Q-network, publish weights, checkpoint."""
        settings = settings_or_exit(
            config,
            {
                "zenoh": zenoh_overrides(run, connect, listen),
                "learner": {
                    "checkpoint_dir": str(checkpoint_dir) if checkpoint_dir else None,
                    "tensorboard_dir": str(tensorboard_dir) if tensorboard_dir else None,
                    "total_updates": updates,
                    "mode": mode,
                    "teacher": str(teacher) if teacher else None,
                    "architecture": value(architecture),
                    "device": device,
                },
            },
            sets=set_,
        )
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s learner %(levelname)s %(message)s"
        )
        # Before torch loads OpenMP. With one thread (the default, for cores shared with the
        # actors) idle OpenMP threads sleep instead of spinning. With more (a learner given its
        # own cores) they spin: sleeping workers made 2-thread updates 2x slower (158 against
        # 327 updates/s for late-acc, docs/models.md).
        if settings.learner.threads == 1:
            os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        from fusionrl.learner.learner import run_learner

        try:
            record = run_learner(settings, ident=ident)
        except ValueError as exc:  # a teacher that does not fit, a bad checkpoint, no CUDA
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        if settings.learner.checkpoint_dir:
            learner_summary(Path(settings.learner.checkpoint_dir) / SUMMARY_FILE, settings, record)
        typer.echo(
            f"learner stopped at learner step {record.get('learner/learner_steps')} "
            f"(weights version {record.get('learner/weights_version')})",
            err=True,
        )

    bench_app.command("learner")(bench_learner)


def bench_learner(
    json_out: JsonOpt = False,
    architecture: Annotated[
        list[Architecture] | None,
        typer.Option(
            "--architecture",
            help="Q-network of Table I or a variant (repeatable); default Table I's seven.",
        ),
    ] = None,
    threads: Annotated[
        int | None,
        typer.Option(
            help="torch intra-op threads (default: 2; with --preset, --config or --set: the "
            "learner's own setting, learner.threads, 1 unless set)."
        ),
    ] = None,
    preset: Annotated[
        Preset | None,
        typer.Option(
            "--preset",
            help="Time this preset's update (fusion train --preset) instead of the defaults' "
            "double DQN.",
        ),
    ] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    batch_size: Annotated[int, typer.Option(help="Minibatch size (paper: 32).")] = _BATCH_SIZE,
    device: Annotated[
        Device,
        typer.Option(
            "--device", help="Where the network runs: auto (CUDA when present), cpu, cuda."
        ),
    ] = "cpu",
    rounds: Annotated[int, typer.Option(help="Timed rounds per figure.")] = 7,
    per_round: Annotated[int, typer.Option(help="Updates (or forwards) per round.")] = 40,
    warmup: Annotated[int, typer.Option(help="Untimed updates before timing.")] = 30,
    profile: Annotated[
        bool,
        typer.Option(
            "--profile",
            help="Instead of timing, print torch.profiler's table of 50 updates per "
            "architecture (aten calls by self time).",
        ),
    ] = False,
) -> None:
    """Updates/s of the full double-DQN step and inference samples/s, per architecture."""
    from fusionrl.models import ARCHITECTURES

    names = tuple(value(a) for a in architecture) if architecture else ARCHITECTURES
    preset = value(preset)
    recipe_given = preset is not None or config is not None or bool(set_)
    learner_cfg = (
        settings_or_exit(config, preset=preset, sets=set_).learner if recipe_given else None
    )
    if threads is None:
        threads = learner_cfg.threads if learner_cfg is not None else 2
    recipe = (
        " ".join(
            [f"preset {preset}"] * (preset is not None)
            + [f"config {config}"] * (config is not None)
            + [f"--set {item}" for item in set_ or ()]
        )
        or "default"
    )
    for name, given in (
        ("threads", threads),
        ("batch-size", batch_size),
        ("rounds", rounds),
        ("per-round", per_round),
    ):
        if given < 1:
            typer.echo(f"error: --{name} must be >= 1, got {given}", err=True)
            raise typer.Exit(2)

    if profile:
        import torch

        from fusionrl.learner.bench import profile_update

        if device == "cuda" and not torch.cuda.is_available():
            typer.echo("error: --device cuda, but torch sees no CUDA device", err=True)
            raise typer.Exit(2)
        dev = torch.device("cuda" if device != "cpu" and torch.cuda.is_available() else "cpu")
        for name in names:
            table = profile_update(
                name, batch_size=batch_size, device=dev, threads=threads, config=learner_cfg
            )
            typer.echo(table)
        return

    from fusionrl.learner.bench import run_bench  # the bench times fusionrl.learner.rules' update

    result = run_bench(
        architectures=names,
        threads=threads,
        batch_size=batch_size,
        device=device,
        rounds=rounds,
        per_round=per_round,
        warmup=max(0, warmup),
        progress=lambda m: typer.echo(m, err=True),
        config=learner_cfg,
        recipe=recipe,
    )
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"learner bench: {result['recipe']} update, {result['device']}, "
        f"{result['threads']} threads, batch "
        f"{result['batch_size']}, load avg {result['load_avg_1m_before']} -> "
        f"{result['load_avg_1m_after']} (best of {rounds} rounds; median in brackets)"
    )
    typer.echo(
        f"reference: a 1024^3 float32 matrix product runs at "
        f"{result['reference_gemm_gflop_per_s']:.0f} GFLOP/s; 'limit' is an update's FLOPs "
        "at that rate"
    )
    typer.echo(
        f"{'architecture':12s} {'params':>8s} {'updates/s':>18s} {'ms/upd':>7s} "
        f"{'MFLOP':>6s} {'GFLOP/s':>7s} {'limit':>6s} {'of it':>6s} "
        f"{'infer B=64 /s':>14s} {'infer B=256 /s':>15s}"
    )
    for name, r in result["architectures"].items():
        u = r["updates_per_s"]
        inf = r["inference_samples_per_s"]
        cols = [f"{inf[b]['best']:.0f} ({inf[b]['median']:.0f})" for b in ("64", "256") if b in inf]
        typer.echo(
            f"{name:12s} {r['parameters']:8d} {u['best']:8.0f} ({u['median']:6.0f}) "
            f"{r['ms_per_update_best']:7.2f} {r['mflop_per_update']:6.0f} "
            f"{r['gflop_per_s_best']:7.1f} {r['arithmetic_limit_updates_per_s']:6.0f} "
            f"{r['fraction_of_arithmetic_limit']:6.0%} " + " ".join(f"{c:>14s}" for c in cols)
        )
