"""``fusion robot record`` and ``fusion robot replay``: a run's ROS 2 topics as a rosbag2 (MCAP),
and a bag fed back into a policy (fusionrl/robot/ros/bag.py)."""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import json
from pathlib import Path
from typing import Annotated

import typer

from fusionrl.core.options import (
    ConfigOpt,
    ConnectOpt,
    RunOpt,
    SetOpt,
    settings_or_exit,
    zenoh_overrides,
)

__all__ = ["register"]

Optional_Float = float | None
Optional_Int = int | None


def register(robot_app: typer.Typer) -> None:
    @robot_app.command("record")
    def record_cmd(
        out: Annotated[Path, typer.Option("--out", help="The bag directory to create.")],
        duration_s: Annotated[
            Optional_Float, typer.Option("--duration-s", help="Stop after this long (s).")
        ] = None,
        ros_domain_id: Annotated[
            Optional_Int,
            typer.Option(
                "--ros-domain-id",
                min=0,
                max=232,
                help="ROS_DOMAIN_ID of the run's topics (robot.ros_domain_id, 0).",
            ),
        ] = None,
        run: RunOpt = None,
        connect: ConnectOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
    ) -> None:
        """Record /robot/scan, /corner1/scan, /corner2/scan, /cmd_vel and /robot/action (a run
        with --wire ros2) into a rosbag2 with MCAP storage, until SIGINT or --duration-s."""
        from fusionrl.robot.ros.bag import record

        if out.exists():
            typer.echo(f"error: --out {out}: exists (a bag is a new directory)", err=True)
            raise typer.Exit(2)
        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_
        )
        domain = (
            ros_domain_id if ros_domain_id is not None else settings.robot.get("ros_domain_id", 0)
        )
        if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
            typer.echo(f"error: robot.ros_domain_id: {domain!r} is not in 0..232", err=True)
            raise typer.Exit(2)
        try:
            counts = record(settings.zenoh, domain_id=domain, out=out, duration_s=duration_s)
        except RuntimeError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        typer.echo(json.dumps({"bag": str(out), "messages": counts}))

    @robot_app.command("replay")
    def replay_cmd(
        bag: Annotated[Path, typer.Argument(help="A bag from fusion robot record.")],
        weights: Annotated[Path, typer.Option("--weights", help="Policy: .onnx or .safetensors.")],
        max_age_s: Annotated[float, typer.Option("--max-age-s", help="As the run's (s).")] = 0.1,
        wait_s: Annotated[float, typer.Option("--wait-s", help="As the run's (s).")] = 0.05,
        tick_s: Annotated[float, typer.Option("--tick-s", help="As the run's (s).")] = 0.1,
    ) -> None:
        """Feed a bag's scans to a policy through the policy node's fusion; print how often its
        actions agree with the recorded /robot/action."""
        from fusionrl.robot.inference import load_policy
        from fusionrl.robot.ros.bag import replay_bag

        try:
            policy = load_policy(weights)
            report = replay_bag(bag, policy, max_age_s=max_age_s, wait_s=wait_s, tick_s=tick_s)
        except (ValueError, RuntimeError, FileNotFoundError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        typer.echo(json.dumps(report))
