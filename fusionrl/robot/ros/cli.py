"""``fusion robot record``, ``fusion robot replay`` and ``fusion robot bag info``: a run's ROS 2
topics as a rosbag2 (MCAP), a bag fed back into a policy, and what a bag holds
(fusionrl/robot/ros/bag.py)."""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import json
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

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

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


def register(robot_app: typer.Typer) -> None:
    @robot_app.command("record")
    def record_cmd(
        out_dir: Annotated[Path, typer.Option("--out-dir", help="The bag directory to create.")],
        duration_s: Annotated[
            Optional_Float, typer.Option("--duration-s", help="Stop after this long (s).")
        ] = None,
        ros_domain_id: Annotated[
            Optional_Int,
            typer.Option(
                "--ros-domain-id",
                min=0,
                max=232,
                help="The ROS domain of the run's topics (over robot.ros_domain_id, then the "
                "environment's ROS_DOMAIN_ID, then 0).",
            ),
        ] = None,
        run: RunOpt = None,
        connect: ConnectOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        json_out: JsonOpt = False,
    ) -> None:
        """Record /robot/scan, /corner1/scan, /corner2/scan, /cmd_vel and /robot/action (a run
        with --wire ros2) into a rosbag2 with MCAP storage, until SIGINT or --duration-s."""
        from fusionrl.core.config import ConfigError
        from fusionrl.robot.config import ROS_DOMAIN_MAX, ros_domain_from_env
        from fusionrl.robot.ros.bag import record

        if out_dir.exists():
            typer.echo(f"error: --out-dir {out_dir}: exists (a bag is a new directory)", err=True)
            raise typer.Exit(2)
        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_
        )
        domain = ros_domain_id
        if domain is None:
            domain = settings.robot.get("ros_domain_id")
        if domain is None:
            try:
                domain = ros_domain_from_env(os.environ)
            except ConfigError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from exc
        domain = 0 if domain is None else domain
        ok = isinstance(domain, int) and not isinstance(domain, bool)
        if not ok or not 0 <= domain <= ROS_DOMAIN_MAX:
            typer.echo(
                f"error: robot.ros_domain_id: {domain!r} is not in 0..{ROS_DOMAIN_MAX}", err=True
            )
            raise typer.Exit(2)
        try:
            counts = record(settings.zenoh, domain_id=domain, out=out_dir, duration_s=duration_s)
        except RuntimeError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        result = {"bag": str(out_dir), "ros_domain_id": domain, "messages": counts}
        if json_out:
            typer.echo(json.dumps(result))
            return
        topics = {k: v for k, v in counts.items() if k.startswith("/")}
        typer.echo(
            f"recorded {sum(topics.values())} messages on ROS domain {domain} into {out_dir}"
        )
        for name, n in sorted(counts.items()):
            typer.echo(f"  {name:<16} {n}")

    @robot_app.command("replay")
    def replay_cmd(
        bag: Annotated[Path, typer.Argument(help="A bag from fusion robot record.")],
        weights: Annotated[Path, typer.Option("--weights", help="Policy: .onnx or .safetensors.")],
        max_age_s: Annotated[float, typer.Option("--max-age-s", help="As the run's (s).")] = 0.1,
        wait_s: Annotated[float, typer.Option("--wait-s", help="As the run's (s).")] = 0.05,
        tick_s: Annotated[float, typer.Option("--tick-s", help="As the run's (s).")] = 0.1,
        json_out: JsonOpt = False,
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
        if json_out:
            typer.echo(json.dumps(report))
            return
        share = "-" if report["agreement"] is None else f"{report['agreement']:.1%}"
        refused = ", ".join(f"{k} {n}" for k, n in sorted(report["refused"].items())) or "none"
        typer.echo(
            f"{report['bag']} ({report['mode']}): {report['agreeing']} of {report['actions']} "
            f"recorded actions agree ({share}); {report['scans']} scans, refused: {refused}"
        )
        for d in report["disagreements"]:
            typer.echo(
                f"  at log time {d['log_time_ns']} ns: recorded {d['recorded']}, "
                f"replayed {d['replayed']}"
            )

    bag_app = typer.Typer(help="What a rosbag2 from fusion robot record holds.")
    robot_app.add_typer(bag_app, name="bag")

    @bag_app.command("info")
    def bag_info_cmd(
        path: Annotated[Path, typer.Argument(help="A bag: a rosbag2 directory, or an .mcap file.")],
        json_out: JsonOpt = False,
    ) -> None:
        """As ros2 bag info: the bag's files and size, its duration, first and last message,
        and each topic's type and message count; a damaged or truncated bag is refused,
        naming the file."""
        from fusionrl.robot.ros.bag import BagError, bag_info

        try:
            info = bag_info(path)
        except (BagError, RuntimeError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        if json_out:
            typer.echo(json.dumps(info))
            return
        _print_info(info)


def _size(n: int) -> str:
    """Bytes as ros2 bag info gives them: ``812 B``, ``15.2 KiB``, ``3.4 MiB``."""
    if n < 1024:
        return f"{n} B"
    value = n / 1024
    for unit in ("KiB", "MiB"):
        if value < 1024:
            return f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} GiB"


def _stamp(ns: int | None) -> str:
    """``Jan 02 2026 10:00:00.123456789 (1767348000.123456789)``, local time as ros2 bag info."""
    if ns is None:
        return "-"
    sec, frac = divmod(ns, 10**9)
    local = datetime.fromtimestamp(sec, tz=UTC).astimezone()
    return f"{local:%b %d %Y %H:%M:%S}.{frac:09d} ({sec}.{frac:09d})"


def _print_info(info: dict[str, Any]) -> None:
    storage = [f["path"] for f in info["files"] if not f["path"].endswith("metadata.yaml")]
    duration_ns = 0 if info["start_ns"] is None else info["end_ns"] - info["start_ns"]
    sec, frac = divmod(duration_ns, 10**9)
    lines = [
        ("Files", storage[0] if storage else "-"),
        *(("", f) for f in storage[1:]),
        ("Bag size", _size(info["size_bytes"])),
        ("Storage id", info["storage"]),
        ("ROS Distro", info["ros_distro"] or "-"),
        ("Duration", f"{sec}.{frac:09d}s"),
        ("Start", _stamp(info["start_ns"])),
        ("End", _stamp(info["end_ns"])),
        ("Messages", str(info["messages"])),
    ]
    for k, t in enumerate(info["topics"]):
        lines.append(
            (
                "Topic information" if k == 0 else "",
                f"Topic: {t['topic']} | Type: {t['type']} | Count: {t['count']} | "
                f"Serialization Format: {t['serialization_format']}",
            )
        )
    for label, value in lines:
        typer.echo(f"{label + ':' if label else '':<19}{value}")
