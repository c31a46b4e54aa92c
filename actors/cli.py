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
    import numpy as np

    from actors.arena.env import SearchPickEnv
    from actors.arena.render import write_gif, write_png

    try:
        env = SearchPickEnv(backend=backend, config=arena, render_mode="rgb_array")
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    policy = _policy(weights, env, seed)
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    ret = 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        ret += float(reward)
        frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    gif = write_gif([f for f in frames if f is not None], out / "episode.gif")
    png = write_png(np.asarray(frames[-1]), out / "episode.png")
    typer.echo(
        f"episode: {len(frames) - 1} steps, return {ret:.3f}, success {info['success']}, "
        f"final distance {info['distance']:.3f} m"
    )
    typer.echo(f"wrote {gif}")
    typer.echo(f"wrote {png}")


def _policy(weights: Path | None, env: Any, seed: int) -> Any:
    """A function obs -> action: uniformly random, or greedy on the given weights."""
    if weights is None:
        rng = __import__("numpy").random.default_rng(seed)
        return lambda obs: int(rng.integers(env.action_space.n))
    try:
        import torch

        from models import weights as weights_io
    except ModuleNotFoundError as exc:
        typer.echo(f"error: --weights needs the models package ({exc})", err=True)
        raise typer.Exit(2) from exc
    try:
        net = weights_io.build(weights_io.load(weights))
    except (OSError, ValueError) as exc:
        typer.echo(f"error: cannot load weights {weights}: {exc}", err=True)
        raise typer.Exit(2) from exc

    def act(obs: dict[str, Any]) -> int:
        with torch.no_grad():
            scans = torch.as_tensor(obs["scans"]).unsqueeze(0)
            present = torch.as_tensor(obs["present"], dtype=torch.bool).unsqueeze(0)
            return int(net(scans, present).argmax(dim=1).item())

    return act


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
        typer.echo(json.dumps({"bench": "env", "cpus": cpus, "seconds_per_case": seconds,
                               "results": rows}))
        return
    typer.echo(f"env steps/s on CPU {cpus[0]} ({seconds:.1f} s per case): per wall s, per CPU s")
    for r in rows:
        floor = r["floor_env_steps_per_s"]
        verdict = "" if floor is None else (
            f"  (floor {floor:,.0f}: {'ok' if r['meets_floor'] else 'BELOW'})"
        )
        typer.echo(
            f"  {r['backend']:<14} K={r['num_envs']:<3} {r['env_steps_per_s']:>10,.0f} "
            f"{r['env_steps_per_cpu_s']:>10,.0f}{verdict}"
        )
