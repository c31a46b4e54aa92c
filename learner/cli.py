"""`fusion learner`: the learner process (learner/learner.py, :func:`run_learner`)."""

# No `from __future__ import annotations`: typer evaluates the option types, which are
# imported inside register() (fusion.cli imports this module while it loads).

import json
import logging
import os
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``fusion learner`` to the CLI root and ``learner`` to ``fusion bench``."""
    from fusion.cli import (
        ConfigOpt,
        ConnectOpt,
        JsonOpt,
        ListenOpt,
        RunOpt,
        settings_or_exit,
        zenoh_overrides,
    )

    @app.command("learner")
    def learner_command(
        run: RunOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        config: ConfigOpt = None,
        checkpoint_dir: Annotated[
            Path | None,
            typer.Option("--checkpoint-dir", help="Checkpoints (resumes from the newest)."),
        ] = None,
        tensorboard_dir: Annotated[
            Path | None, typer.Option("--tensorboard-dir", help="TensorBoard log folder.")
        ] = None,
        total_updates: Annotated[
            int | None, typer.Option("--total-updates", help="Budget in minibatches (paper: 1.5M).")
        ] = None,
        mode: Annotated[
            str | None,
            typer.Option("--mode", help="dqn (Eq. 2) or refine (Eq. 3, needs --teacher)."),
        ] = None,
        teacher: Annotated[
            Path | None, typer.Option("--teacher", help="Teacher weights for --mode refine.")
        ] = None,
        architecture: Annotated[
            str | None, typer.Option("--architecture", help="Q-network of Table I.")
        ] = None,
        device: Annotated[
            str | None, typer.Option("--device", help="auto (CUDA when present), cpu, cuda.")
        ] = None,
        ident: Annotated[
            str, typer.Option("--id", help="Id in stats/ and alive/ keys.")
        ] = "learner",
    ) -> None:
        """Sample from the replay, update the Q-network, publish weights, checkpoint."""
        # Before torch loads OpenMP: idle threads sleep instead of spinning on shared cores.
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        settings = settings_or_exit(
            config,
            {
                "zenoh": zenoh_overrides(run, connect, listen),
                "learner": {
                    "checkpoint_dir": str(checkpoint_dir) if checkpoint_dir else None,
                    "tensorboard_dir": str(tensorboard_dir) if tensorboard_dir else None,
                    "total_updates": total_updates,
                    "mode": mode,
                    "teacher": str(teacher) if teacher else None,
                    "architecture": architecture,
                    "device": device,
                },
            },
        )
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s learner %(levelname)s %(message)s"
        )
        from learner.learner import run_learner

        try:
            record = run_learner(settings, ident=ident)
        except ValueError as exc:  # a teacher that does not fit, a bad checkpoint, no CUDA
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        typer.echo(
            f"learner stopped at learner step {record.get('learner/learner_steps')} "
            f"(weights version {record.get('learner/weights_version')})",
            err=True,
        )

    if any(c.name == "learner" for c in bench_app.registered_commands):
        return  # another package measures the update rule already; do not shadow it

    @bench_app.command("learner")
    def bench_learner_command(
        json_out: JsonOpt = False,
        seconds: Annotated[float, typer.Option("--seconds", help="Seconds per case.")] = 3.0,
        architecture: Annotated[
            list[str] | None, typer.Option("--architecture", help="Q-networks (repeatable).")
        ] = None,
        mode: Annotated[str, typer.Option("--mode", help="dqn or refine.")] = "dqn",
        threads: Annotated[
            list[int] | None, typer.Option("--threads", help="torch threads (repeatable).")
        ] = None,
        device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")] = "auto",
    ) -> None:
        """Updates/s of the learner's step (batch 32, synthetic batches, no zenoh)."""
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        from learner.learner import bench_updates

        cases = []
        for arch in architecture or ["late-acc"]:
            for n in threads or [1]:
                case = bench_updates(
                    architecture=arch, mode=mode, seconds=seconds, threads=n, device=device
                )
                typer.echo(
                    f"{arch:12s} {mode} {case['device']} threads={n}: "
                    f"{case['updates_per_s']:7.1f} updates/s",
                    err=json_out,
                )
                cases.append(case)
        if json_out:
            typer.echo(json.dumps({"bench": "learner", "cases": cases}))
