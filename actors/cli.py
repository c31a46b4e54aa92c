"""Arena commands: ``fusion render`` (a GIF and a PNG of one episode) and ``fusion bench env``."""

# No `from __future__ import annotations`: typer evaluates the option types, and fusion.cli
# (imported inside register(), as fusion.cli imports this module while it loads) provides them.

import json
from pathlib import Path
from typing import Annotated, Any

import typer

OutOpt = Annotated[Path, typer.Option("--out", help="Folder for episode.gif and episode.png.")]
Optional_Path = Path | None
Optional_Str = str | None
Optional_Int = int | None


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``render`` to the root and ``env`` to ``fusion bench``."""
    from fusion.cli import ConfigOpt, JsonOpt, settings_or_exit

    @app.command("render")
    def render_cmd(
        out: OutOpt = Path("runs/render"),
        weights: Annotated[
            Optional_Path,
            typer.Option("--weights", help="A weights file (models.weights) to act greedily with."),
        ] = None,
        backend: Annotated[
            Optional_Str, typer.Option("--backend", help="pybullet or vector.")
        ] = None,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the start and the policy.")] = 0,
        config: ConfigOpt = None,
    ) -> None:
        """Play one episode (random policy, or greedy with --weights); write a GIF and a PNG."""
        settings = settings_or_exit(config)
        render(out=out, weights=weights, backend=backend, seed=seed, arena=settings.arena)

    @bench_app.command("env")
    def bench_env_cmd(
        json_out: JsonOpt = False,
        seconds: Annotated[float, typer.Option("--seconds", help="Seconds per case.")] = 2.0,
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
    from actors.arena.render import greedy_policy, record_episode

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
    """Pin to one core, run :func:`actors.arena.bench.bench_env`, print a table or JSON."""
    from actors.arena.bench import bench_env as run_bench
    from actors.arena.bench import pin_to_one_core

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
