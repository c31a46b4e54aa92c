"""`fusion actor`: one actor process (actors/actor.py, :func:`run_actor`)."""

# No `from __future__ import annotations`: typer evaluates the option types, which are
# imported inside register() (fusion.cli imports this module while it loads).

import json
import logging
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``fusion actor`` to the CLI root and ``actor`` to ``fusion bench``."""
    from fusion.cli import (
        ConfigOpt,
        ConnectOpt,
        JsonOpt,
        ListenOpt,
        RunOpt,
        settings_or_exit,
        zenoh_overrides,
    )

    @app.command("actor")
    def actor_command(
        run: RunOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        config: ConfigOpt = None,
        index: Annotated[
            int, typer.Option("--index", help="Actor index (seed, episode ids, Ape-X epsilon).")
        ] = 0,
        ident: Annotated[
            str | None, typer.Option("--id", help="Actor id in keys (default actor-<index>).")
        ] = None,
        num_envs: Annotated[
            int | None, typer.Option("--num-envs", help="Arenas stepped as one batch (K).")
        ] = None,
        policy: Annotated[
            str | None,
            typer.Option("--policy", help="epsilon-greedy (annealed) or greedy (fixed)."),
        ] = None,
        epsilon: Annotated[
            float | None, typer.Option("--epsilon", help="Fixed epsilon of --policy greedy.")
        ] = None,
        weights: Annotated[
            Path | None,
            typer.Option("--weights", help="Act with this fixed weights file (teacher)."),
        ] = None,
        max_env_steps: Annotated[
            int | None, typer.Option("--max-env-steps", help="Stop after this many env steps.")
        ] = None,
    ) -> None:
        """Step K arenas with the newest weights and push experience to the replay."""
        if index < 0:
            typer.echo(f"error: --index must be >= 0, got {index}", err=True)
            raise typer.Exit(2)
        settings = settings_or_exit(
            config,
            {
                "zenoh": zenoh_overrides(run, connect, listen),
                "actor": {
                    "num_envs": num_envs,
                    "policy": policy,
                    "greedy_epsilon": epsilon,
                    "weights_path": str(weights) if weights else None,
                    "max_env_steps": max_env_steps,
                },
            },
        )
        actor_id = ident or f"actor-{index}"
        logging.basicConfig(
            level=logging.INFO, format=f"%(asctime)s {actor_id} %(levelname)s %(message)s"
        )
        from actors.actor import run_actor

        try:
            record = run_actor(settings, actor_index=index, actor_id=actor_id)
        except ValueError as exc:  # a bad id, a weights file of the wrong architecture
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        typer.echo(
            f"{actor_id} stopped after {record.get('actor/env_steps')} env steps, "
            f"{record.get('actor/episodes')} episodes",
            err=True,
        )

    @bench_app.command("actor")
    def bench_actor_command(
        json_out: JsonOpt = False,
        seconds: Annotated[float, typer.Option("--seconds", help="Seconds per case.")] = 3.0,
        num_envs: Annotated[
            list[int] | None, typer.Option("--num-envs", help="K to measure (repeatable).")
        ] = None,
        architecture: Annotated[
            str, typer.Option("--architecture", help="Q-network.")
        ] = "late-acc",
    ) -> None:
        """Env steps/s of the actor loop without zenoh (env, inference, assembly, encoding)."""
        from actors.actor import bench_actor_loop

        cases = []
        for k in num_envs or [8, 16, 32]:
            case = bench_actor_loop(num_envs=k, seconds=seconds, architecture=architecture)
            typer.echo(
                f"K={k:3d}  {case['env_steps_per_s']:8.0f} env steps/s  share {case['share']}",
                err=json_out,
            )
            cases.append(case)
        if json_out:
            typer.echo(json.dumps({"bench": "actor", "threads": 1, "cases": cases}))
