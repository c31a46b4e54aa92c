"""`fusion replay` and `fusion bench replay`."""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import json
from pathlib import Path
from typing import Annotated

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


def register(app: typer.Typer, bench_app: typer.Typer) -> None:

    @app.command("replay")
    def replay_cmd(
        run: RunOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        capacity: Annotated[int | None, typer.Option(help="Transitions kept (FIFO).")] = None,
        min_size: Annotated[
            int | None, typer.Option("--min-size", help="min_size_to_sample.")
        ] = None,
        snapshot_dir: Annotated[
            Path | None, typer.Option(help="Snapshot folder (restored from at start).")
        ] = None,
        snapshot_period_s: Annotated[
            float | None, typer.Option(help="Seconds between periodic snapshots.")
        ] = None,
        samples_per_insert: Annotated[
            float | None, typer.Option(help="Rate limit: sampled per inserted transition.")
        ] = None,
    ) -> None:
        """Serve the FIFO experience pool until SIGTERM or Ctrl-C (then a final snapshot)."""
        from fusionrl.replay.service import serve
        from fusionrl.replay.snapshot import SnapshotError

        replay = {
            "capacity": capacity,
            "min_size_to_sample": min_size,
            "snapshot_dir": str(snapshot_dir) if snapshot_dir else None,
            "snapshot_period_s": snapshot_period_s,
            "samples_per_insert": samples_per_insert,
        }
        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, listen), "replay": replay}, sets=set_
        )
        try:
            serve(settings)
        except (ValueError, SnapshotError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc

    @bench_app.command("replay")
    def bench_replay_cmd(
        as_json: JsonOpt = False,
        publishers: Annotated[int, typer.Option(help="Publisher processes (P).")] = 2,
        transitions: Annotated[
            int, typer.Option(help="Transitions stored (the table size).")
        ] = 1_000_000,
        sample_s: Annotated[
            float, typer.Option("--duration-s", help="Seconds of timed sampling.")
        ] = 5.0,
        batches_per_fetch: Annotated[int, typer.Option(help="Batches per sample query.")] = 16,
        log_cost_transitions: Annotated[
            int, typer.Option(help="Fill of each log-on / log-off ingest run (0: skip).")
        ] = 200_000,
        log_cost_rounds: Annotated[
            int, typer.Option(help="Log-off then log-on runs, this many times.")
        ] = 2,
    ) -> None:
        """Ingest, sampling, memory, snapshot and restore figures of the replay service."""
        from fusionrl.replay.bench import run_bench

        result = run_bench(
            publishers=publishers,
            transitions=transitions,
            sample_s=sample_s,
            batches_per_fetch=batches_per_fetch,
            log_cost_transitions=log_cost_transitions,
            log_cost_rounds=log_cost_rounds,
        )
        if as_json:
            typer.echo(json.dumps(result))
        else:
            for k, v in result.items():
                typer.echo(f"{k:40s} {v}")
