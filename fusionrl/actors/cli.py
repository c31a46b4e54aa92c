"""The actor role's commands: ``fusion actor`` (one actor process), ``fusion render`` (a GIF and a
PNG of one episode), ``fusion bench env`` and ``fusion bench actor``."""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import json
import logging
from pathlib import Path
from typing import Annotated, Any, Literal

import typer

from fusionrl.core.options import (
    Architecture,
    Backend,
    ConfigOpt,
    ConnectOpt,
    JsonOpt,
    ListenOpt,
    RuleOpt,
    RunOpt,
    SensorSet,
    SetOpt,
    StartsOpt,
    settings_or_exit,
    value,
    zenoh_overrides,
)

OutDirOpt = Annotated[
    Path, typer.Option("--out-dir", help="Folder for episode.gif and episode.png.")
]
Optional_Path = Path | None
Optional_Backend = Backend | None
Optional_Int = int | None
# fusion actor --policy: the actor config's own choices (fusionrl.core.config.actor)
ActorPolicy = Literal["epsilon-greedy", "greedy"]


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``actor`` and ``render`` to the root, ``env`` and ``actor`` to ``fusion bench``."""
    _register_actor(app, bench_app)

    @app.command("render")
    def render_cmd(
        out: OutDirOpt = Path("runs/render"),
        weights: Annotated[
            Optional_Path,
            typer.Option(
                "--weights",
                help="A weights file (fusionrl.models.weights) to act with under --rule "
                "(default: random actions).",
            ),
        ] = None,
        rule: RuleOpt = "auto",
        sensors: Annotated[
            SensorSet,
            typer.Option("--sensors", help="Sensors the policy is given (Fig. 5), as fusion eval."),
        ] = "all",
        starts: StartsOpt = None,
        start: Annotated[
            Optional_Int,
            typer.Option(
                "--start-index",
                min=0,
                help="Play from this start (0: the first) of --starts or of the shipped 100, as "
                "fusion eval does; default: a start the arena draws from --seed.",
            ),
        ] = None,
        backend: Annotated[
            Optional_Backend, typer.Option("--backend", help="The arena's backend.")
        ] = None,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the start and the policy.")] = 0,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        json_out: JsonOpt = False,
    ) -> None:
        """Play one episode (random actions, or a weights file under --rule) and write a GIF and
        a PNG of it."""
        settings = settings_or_exit(config, sets=set_)
        render(
            out=out,
            weights=weights,
            backend=value(backend),
            seed=seed,
            arena=settings.arena,
            rule=value(rule),
            sensors=value(sensors),
            starts=starts,
            start=start,
            json_out=json_out,
        )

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
    rule: str = "auto",
    sensors: str = "all",
    starts: Path | None = None,
    start: int | None = None,
    json_out: bool = False,
) -> None:
    """Play one episode and write ``out/episode.gif`` and ``out/episode.png``; print where (one
    JSON object with ``json_out``). A network acts under ``rule`` (``auto``: the rule its weights
    record, else greedy) as fusion eval's do, and sees the sensor set ``sensors``; the episode
    starts from start ``start`` of ``starts`` (the shipped file when None), or where the arena
    draws it from ``seed``."""
    from fusionrl.actors.episode import record_episode
    from fusionrl.evaluation import EvalError, load_configs

    if weights is None and rule not in ("auto", "greedy"):
        typer.echo(f"error: --rule {rule} applies to a network: give --weights", err=True)
        raise typer.Exit(2)
    if starts is not None and start is None:
        typer.echo("error: --starts needs --start-index N (which of its starts)", err=True)
        raise typer.Exit(2)
    row = None
    try:
        if start is not None:
            configs = load_configs(starts)
            if start >= len(configs):
                raise EvalError(
                    f"--start-index {start}: {starts or 'the shipped file'} holds {len(configs)} "
                    f"starts (0 to {len(configs) - 1})"
                )
            row = configs[start]
        policy, used = _render_policy(weights, rule=rule, sensors=sensors, seed=seed)
        ep = record_episode(policy, out, backend=backend, config=arena, seed=seed, start=row)
    except (EvalError, OSError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if json_out:
        typer.echo(
            json.dumps(
                {
                    **ep,
                    "weights": None if weights is None else str(weights),
                    "action_rule": used,
                    "sensors": sensors,
                    "start": start,
                    "starts": None if start is None else str(starts or "shipped"),
                    "seed": seed,
                }
            )
        )
        return
    typer.echo(
        f"episode: {ep['steps']} steps, return {ep['return']:.3f}, success {ep['success']}, "
        f"final distance {ep['distance_m']:.3f} m"
    )
    typer.echo(f"wrote {ep['gif']}")
    typer.echo(f"wrote {ep['png']}")


def _render_policy(
    weights: Path | None, *, rule: str, sensors: str, seed: int
) -> tuple[Any, str | None]:
    """obs -> action for one arena, and the rule it acts under (None: random actions): the
    weights under ``rule`` (fusionrl.evaluation.resolve_policy, as fusion eval), or random
    actions from ``seed``; both see only the sensor set ``sensors``."""
    import numpy as np

    from fusionrl.core.action_rule import resolve_rule
    from fusionrl.evaluation import apply_sensor_set, resolve_policy
    from fusionrl.models.weights import read_action_rule

    used = None
    if weights is None:
        fn, _ = resolve_policy("random", seed=seed)
    else:
        if not weights.is_file():
            raise ValueError(f"cannot load weights {weights}: no such file")
        recorded = read_action_rule(weights) if rule == "auto" else None
        used, _ = resolve_rule(None if rule == "auto" else rule, recorded)
        fn, _ = resolve_policy(weights, rule=used)

    class Act:
        feedback = getattr(fn, "feedback", None)  # no-loop: told what the arena did

        def __call__(self, obs: dict[str, Any]) -> int:
            scans, present = apply_sensor_set(
                np.asarray(obs["scans"], np.float32)[None],
                np.asarray(obs["present"])[None],
                sensors,
            )
            return int(np.asarray(fn(scans, present)).reshape(-1)[0])

    return Act(), used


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
            ActorPolicy | None,
            typer.Option(
                "--policy",
                help="epsilon-greedy (the default: epsilon annealed with the learner's step, or "
                "fixed by --epsilon) or greedy (the argmax, no exploration).",
            ),
        ] = None,
        epsilon: Annotated[
            float | None,
            typer.Option(
                "--epsilon",
                min=0.0,
                max=1.0,
                help="A fixed epsilon for --policy epsilon-greedy, in place of the annealed one.",
            ),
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
        if policy == "greedy" and epsilon:
            typer.echo(
                f"error: --policy greedy --epsilon {epsilon}: a greedy policy does not explore; "
                f"give --policy epsilon-greedy --epsilon {epsilon} for a fixed epsilon",
                err=True,
            )
            raise typer.Exit(2)
        # A fixed epsilon is the actor config's policy greedy with greedy_epsilon (its annealed
        # epsilon-greedy has no fixed value); greedy alone is greedy_epsilon 0.
        fixed = epsilon is not None
        settings = settings_or_exit(
            config,
            {
                "zenoh": zenoh_overrides(run, connect, listen),
                "actor": {
                    "num_envs": envs,
                    "policy": "greedy" if fixed else policy,
                    "greedy_epsilon": epsilon if fixed else (0.0 if policy == "greedy" else None),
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
            Architecture,
            typer.Option(
                "--architecture",
                help="Q-network: Table I's, or a variant (late-acc-prev, single-prev).",
            ),
        ] = "late-acc",
    ) -> None:
        """Env steps/s of the actor loop without zenoh (env, inference, assembly, encoding)."""
        from fusionrl.actors.actor import bench_actor_loop

        architecture = value(architecture)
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
