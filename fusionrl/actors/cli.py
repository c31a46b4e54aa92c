"""The actor role's commands: ``fusion actor`` (one actor process), ``fusion render`` (a GIF and a
PNG of one episode), ``fusion bench env`` and ``fusion bench actor``."""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import json
import logging
from pathlib import Path
from typing import Annotated, Any

import typer

from fusionrl.core.options import (
    ConfigOpt,
    ConnectOpt,
    JsonOpt,
    ListenOpt,
    RunOpt,
    SetOpt,
    settings_or_exit,
    zenoh_overrides,
)

OutOpt = Annotated[Path, typer.Option("--out", help="Folder for episode.gif and episode.png.")]
Optional_Path = Path | None
Optional_Str = str | None
Optional_Int = int | None


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``actor`` and ``render`` to the root, ``env`` and ``actor`` to ``fusion bench``."""
    _register_actor(app, bench_app)

    @app.command("render")
    def render_cmd(
        out: OutOpt = Path("runs/render"),
        weights: Annotated[
            Optional_Path,
            typer.Option(
                "--weights", help="A weights file (fusionrl.models.weights) to act greedily with."
            ),
        ] = None,
        backend: Annotated[
            Optional_Str, typer.Option("--backend", help="pybullet or vector.")
        ] = None,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the start and the policy.")] = 0,
        config: ConfigOpt = None,
        set_: SetOpt = None,
    ) -> None:
        """Play one episode (random policy, or greedy with --weights); write a GIF and a PNG."""
        settings = settings_or_exit(config, sets=set_)
        render(out=out, weights=weights, backend=backend, seed=seed, arena=settings.arena)

    @bench_app.command("env")
    def bench_env_cmd(
        json_out: JsonOpt = False,
        seconds: Annotated[
            float, typer.Option("--duration-s", help="Seconds of stepping per case.")
        ] = 2.0,
        core: Annotated[
            Optional_Int, typer.Option("--core", help="CPU to pin to (default: lowest allowed).")
        ] = None,
    ) -> None:
        """Env steps/s on one core: pybullet (one env) and vector with K = 1, 16 and 64."""
        bench_env(json_out=json_out, seconds=seconds, core=core)


def render(
    *,
    out: Path,
    weights: Path | None,
    backend: str | None,
    seed: int,
    arena: Any,
) -> None:
    """Play one episode and write ``out/episode.gif`` and ``out/episode.png``; print where."""
    from fusionrl.actors.episode import greedy_policy, record_episode

    policy = None
    if weights is not None:
        try:
            policy = greedy_policy(weights)
        except (OSError, ValueError) as exc:
            typer.echo(f"error: cannot load weights {weights}: {exc}", err=True)
            raise typer.Exit(2) from exc
    try:
        ep = record_episode(policy, out, backend=backend, config=arena, seed=seed)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    typer.echo(
        f"episode: {ep['steps']} steps, return {ep['return']:.3f}, success {ep['success']}, "
        f"final distance {ep['distance_m']:.3f} m"
    )
    typer.echo(f"wrote {ep['gif']}")
    typer.echo(f"wrote {ep['png']}")


def bench_env(*, json_out: bool, seconds: float, core: int | None) -> None:
    """Pin to one core, run :func:`fusionrl.arena.bench.bench_env`, print a table or JSON."""
    from fusionrl.arena.bench import bench_env as run_bench
    from fusionrl.arena.bench import pin_to_one_core

    try:
        cpus = pin_to_one_core(core)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    rows = run_bench(seconds=seconds, progress=lambda m: typer.echo(m, err=True))
    if json_out:
        typer.echo(
            json.dumps({"bench": "env", "cpus": cpus, "seconds_per_case": seconds, "results": rows})
        )
        return
    typer.echo(f"env steps/s on CPU {cpus[0]} ({seconds:.1f} s per case): per wall s, per CPU s")
    for r in rows:
        floor = r["floor_env_steps_per_s"]
        verdict = (
            ""
            if floor is None
            else (f"  (floor {floor:,.0f}: {'ok' if r['meets_floor'] else 'BELOW'})")
        )
        typer.echo(
            f"  {r['backend']:<14} K={r['num_envs']:<3} {r['env_steps_per_s']:>10,.0f} "
            f"{r['env_steps_per_cpu_s']:>10,.0f}{verdict}"
        )


def _register_actor(app: typer.Typer, bench_app: typer.Typer) -> None:
    """``fusion actor`` (:func:`fusionrl.actors.actor.run_actor`) and ``fusion bench actor``."""

    @app.command("actor")
    def actor_command(
        run: RunOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        index: Annotated[
            int, typer.Option("--index", help="Actor index (seed, episode ids, Ape-X epsilon).")
        ] = 0,
        ident: Annotated[
            str | None, typer.Option("--id", help="Actor id in keys (default actor-<index>).")
        ] = None,
        envs: Annotated[
            int | None, typer.Option("--envs", help="Arenas stepped as one batch (K).")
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
                    "num_envs": envs,
                    "policy": policy,
                    "greedy_epsilon": epsilon,
                    "weights_path": str(weights) if weights else None,
                    "max_env_steps": max_env_steps,
                },
            },
            sets=set_,
        )
        actor_id = ident or f"actor-{index}"
        logging.basicConfig(
            level=logging.INFO, format=f"%(asctime)s {actor_id} %(levelname)s %(message)s"
        )
        from fusionrl.actors.actor import run_actor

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

    @app.command("evaluator")
    def evaluator_command(
        run: RunOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        period_updates: Annotated[
            int | None,
            typer.Option(
                "--period-updates", help="Evaluate at every multiple of this learner step."
            ),
        ] = None,
        episodes: Annotated[
            int | None, typer.Option("--episodes", help="Fixed starts of each evaluation.")
        ] = None,
        tensorboard_dir: Annotated[
            Path | None, typer.Option("--tensorboard-dir", help="TensorBoard folder.")
        ] = None,
        best: Annotated[
            Path | None, typer.Option("--best", help="Keep the best-scoring weights here.")
        ] = None,
    ) -> None:
        """Learning curves: evaluate the learner's newest weights greedily every N updates."""
        settings = settings_or_exit(
            config,
            {
                "zenoh": zenoh_overrides(run, connect, listen),
                "evaluator": {
                    "period_updates": period_updates,
                    "episodes": episodes,
                    "tensorboard_dir": str(tensorboard_dir) if tensorboard_dir else None,
                    "best_path": str(best) if best else None,
                },
            },
            sets=set_,
        )
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s evaluator %(levelname)s %(message)s"
        )
        from fusionrl.actors.evaluator_process import run_evaluator

        record = run_evaluator(settings)
        typer.echo(f"evaluator stopped; last: {record or 'no evaluation'}", err=True)

    @bench_app.command("actor")
    def bench_actor_command(
        json_out: JsonOpt = False,
        seconds: Annotated[
            float, typer.Option("--duration-s", help="Seconds of stepping per case.")
        ] = 3.0,
        envs: Annotated[
            list[int] | None, typer.Option("--envs", help="K to measure (repeatable).")
        ] = None,
        architecture: Annotated[
            str, typer.Option("--architecture", help="Q-network.")
        ] = "late-acc",
    ) -> None:
        """Env steps/s of the actor loop without zenoh (env, inference, assembly, encoding)."""
        from fusionrl.actors.actor import bench_actor_loop

        cases = []
        for k in envs or [8, 16, 32]:
            case = bench_actor_loop(num_envs=k, seconds=seconds, architecture=architecture)
            typer.echo(
                f"K={k:3d}  {case['env_steps_per_s']:8.0f} env steps/s  share {case['share']}",
                err=json_out,
            )
            cases.append(case)
        if json_out:
            typer.echo(json.dumps({"bench": "actor", "threads": 1, "cases": cases}))
