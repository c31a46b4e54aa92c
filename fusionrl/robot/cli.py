"""The robot side's commands: ``fusion robot`` (everything on one machine) and its parts,
``fusion robot sensor``, ``fusion robot policy`` and ``fusion robot plant``, one per process.

Every part takes the same timing and link options, so that the same processes run on separate
hosts (``--connect`` to a shared router), laid over the settings' ``[robot]`` section (TOML,
``FUSION_ROBOT__*``, ``--set robot.*``; docs/cli.md). A bad value fails at start naming the
field.
"""

# No `from __future__ import annotations`: typer evaluates the option types at registration.

import functools
import inspect
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from fusionrl.core.options import (
    ConfigOpt,
    ConnectOpt,
    RunOpt,
    SetOpt,
    settings_or_exit,
    zenoh_overrides,
)

if TYPE_CHECKING:
    from fusionrl.robot.config import RobotConfig

Optional_Float = float | None
Optional_Int = int | None
Optional_Path = Path | None
Optional_Str = str | None
Optional_Bool = bool | None
Strs = list[str] | None
# The choices of the robot config's fields (fusionrl.robot.config.RobotConfig) and its sensors
# (fusionrl.core.spec.SENSORS); tests/unit/test_cli_vocabulary.py holds them equal.
DeadlineChoice = Literal["adaptive", "fixed"]
WireChoice = Literal["fusion", "ros2"]
PlantInputChoice = Literal["action", "cmd_vel"]
SensorChoice = Literal["robot", "corner1", "corner2"]

TickOpt = Annotated[Optional_Float, typer.Option("--tick-s", help="Control period (s), 0.1.")]
WaitOpt = Annotated[
    Optional_Float,
    typer.Option("--wait-s", help="Policy: how long a tick waits for its scans (s), 0.05."),
]
DeadlineOpt = Annotated[
    DeadlineChoice | None,
    typer.Option(
        "--deadline",
        help="Policy, real time: adaptive (each lidar waited for as long as its "
        "link's recent scans took, at most --wait-s; default) or fixed (--wait-s for every "
        "lidar).",
    ),
]
MaxAgeOpt = Annotated[
    Optional_Float,
    typer.Option("--max-age-s", help="Policy: a scan older than this is absent (s), 0.1."),
]
LockstepOpt = Annotated[
    Optional_Bool,
    typer.Option(
        "--lockstep/--realtime",
        help="Lock-step on a virtual clock (the plant waits for each action, no sleeping) or "
        "real time on the wall clock (default).",
    ),
]
SeedOpt = Annotated[Optional_Int, typer.Option("--seed", help="Seed of the link models.")]
LossOpt = Annotated[
    Strs,
    typer.Option("--loss", help="SENSOR=P: independent scan loss (corner1, corner2, corners)."),
]
BurstOpt = Annotated[
    Strs,
    typer.Option(
        "--burst",
        help="SENSOR=ENTER:EXIT: Gilbert-Elliott bursts, per-scan probabilities of "
        "entering and leaving the bad state (which loses every scan).",
    ),
]
DelayOpt = Annotated[Strs, typer.Option("--delay", help="SENSOR=S: fixed link delay (s).")]
JitterOpt = Annotated[
    Strs, typer.Option("--jitter", help="SENSOR=S: mean exponential extra delay (s).")
]
OutageOpt = Annotated[
    Strs,
    typer.Option(
        "--outage",
        help="SENSOR=EVERY:LENGTH: outages of LENGTH s starting on average every EVERY s.",
    ),
]
StatsOpt = Annotated[
    Optional_Float, typer.Option("--stats-period-s", help="Period of stats records (s).")
]
WireOpt = Annotated[
    WireChoice | None,
    typer.Option(
        "--wire",
        help="fusion (our scan and action messages, default) or ros2 (LaserScan, "
        "Twist on /cmd_vel and the action as ROS 2 topics, the rmw_zenoh way; docs/robot.md).",
    ),
]
RosDomainOpt = Annotated[
    Optional_Int,
    typer.Option(
        "--ros-domain-id",
        help="The ROS domain with --wire ros2 (over robot.ros_domain_id, then the "
        "environment's ROS_DOMAIN_ID, then 0).",
    ),
]
PlantInputOpt = Annotated[
    PlantInputChoice | None,
    typer.Option(
        "--plant-input",
        help="Plant: action (robot/action, default) or cmd_vel (with --wire "
        "ros2: the Twist on /cmd_vel, the grip from /robot/action, as a real base).",
    ),
]


# The LinkOptions fields that describe a corner link (fusionrl.robot.config.parse_links); the rest
# are the parts' timing (fusionrl.robot.config.build_config).
_LINK_SPECS = ("loss", "burst", "delay", "jitter", "outage")


@dataclass(frozen=True)
class LinkOptions:
    """The timing and link options every robot part takes, one set for all four commands (so
    the processes of one run agree); each field's annotation is its typer option, and None
    leaves fusionrl.robot.config's default."""

    tick_s: TickOpt = None
    wait_s: WaitOpt = None
    deadline: DeadlineOpt = None
    max_age_s: MaxAgeOpt = None
    lockstep: LockstepOpt = None
    seed: SeedOpt = None
    stats_period_s: StatsOpt = None
    wire: WireOpt = None
    ros_domain_id: RosDomainOpt = None
    plant_input: PlantInputOpt = None
    loss: LossOpt = None
    burst: BurstOpt = None
    delay: DelayOpt = None
    jitter: JitterOpt = None
    outage: OutageOpt = None

    def config(self, section: dict[str, Any] | None = None) -> "RobotConfig":
        """The validated :class:`fusionrl.robot.config.RobotConfig`: these options over ``section``
        (the settings' ``[robot]``: TOML, FUSION_ROBOT__*, --set robot.*), a link option over
        that corner's fields there; a bad value ends the command with the field's name and
        exit code 2."""
        from fusionrl.core.config import ConfigError
        from fusionrl.robot.config import build_config, parse_links, ros_domain_default

        base = dict(section or {})
        given = {k: v for k, v in self.values().items() if v is not None}
        try:
            flags = parse_links({k: given.pop(k, None) or [] for k in _LINK_SPECS})
            links = base.pop("links", None) or {}
            if not isinstance(links, dict):
                raise ConfigError(f"robot.links: expected a table per corner, got {links!r}")
            merged = {c: {**(links.get(c) or {}), **v} for c, v in flags.items()}
            merged.update({c: v for c, v in links.items() if c not in merged})
            return build_config(ros_domain_default({**base, **given}, os.environ), merged)
        except ConfigError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc

    def values(self) -> dict[str, Any]:
        """The options by name, in the order of the command line."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def with_link_options(command: Callable[..., None]) -> Callable[..., None]:
    """Give a command the options of :class:`LinkOptions` in place of its ``link`` parameter;
    typer sees every option, the command gets one ``LinkOptions``."""
    signature = inspect.signature(command)
    names = [f.name for f in fields(LinkOptions)]
    params: list[inspect.Parameter] = []
    for p in signature.parameters.values():
        if p.name != "link":
            params.append(p)
            continue
        params += [
            inspect.Parameter(f.name, p.kind, default=None, annotation=f.type)
            for f in fields(LinkOptions)
        ]

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        link = LinkOptions(**{name: kwargs.pop(name) for name in names})
        command(*args, link=link, **kwargs)

    wrapper.__signature__ = signature.replace(parameters=params)  # type: ignore[attr-defined]
    # typer reads the annotations too: the options', not the one ``link`` they replace
    wrapper.__annotations__ = {p.name: p.annotation for p in params}
    return wrapper


def _forward(**values: Any) -> list[str]:
    """Options as a child's argv (the launcher passes them on verbatim)."""
    argv: list[str] = []
    for name, value in values.items():
        flag = "--" + name.replace("_", "-")
        if value is None:
            continue
        if name == "lockstep":
            argv.append("--lockstep" if value else "--realtime")
        elif isinstance(value, list):
            for item in value:
                argv += [flag, str(item)]
        else:
            argv += [flag, str(value)]
    return argv


def _logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add the ``robot`` group: the one-machine launcher and its three parts."""
    robot_app = typer.Typer(
        help="The robot side (docs/robot.md): sensor nodes, a lossy link, the policy node and "
        "the plant over zenoh. Without a subcommand: all of them on this machine.",
        invoke_without_command=True,
        no_args_is_help=False,
    )
    app.add_typer(robot_app, name="robot")
    _register_table(robot_app)
    _register_trace(robot_app)
    _register_crosscheck(robot_app)
    from fusionrl.robot.ros.cli import register as register_ros

    register_ros(robot_app)  # record and replay of the ROS 2 topics (fusionrl/robot/ros/bag.py)

    @bench_app.command("robot")
    def bench_robot_cmd(
        weights: Annotated[Path, typer.Option("--weights", help="A weights file (safetensors).")],
        calls: Annotated[
            int, typer.Option("--calls", min=10, help="Decisions per runtime.")
        ] = 2000,
        json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    ) -> None:
        """The policy node's inference, one observation at a time: ONNX (onnxruntime) against
        torch, on one thread, for the same network."""
        from fusionrl.robot.bench import bench_inference

        try:
            figures = bench_inference(weights, calls=calls)
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        if json_out:
            typer.echo(json.dumps(figures))
            return
        for kind, f in figures["runtimes"].items():
            typer.echo(
                f"{kind}: p50 {1000 * f['p50_s']:.3f} ms, p99 {1000 * f['p99_s']:.3f} ms, "
                f"mean {1000 * f['mean_s']:.3f} ms over {f['calls']} decisions"
            )

    @bench_app.command("wire")
    def bench_wire_cmd(
        calls: Annotated[int, typer.Option("--calls", min=10, help="Scans per wire.")] = 5000,
        json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    ) -> None:
        """A scan's encode and decode time and its bytes on the link: our own message against a
        ROS 2 LaserScan with rmw_zenoh's attachment."""
        from fusionrl.robot.bench import bench_wire

        figures = bench_wire(calls=calls)
        if json_out:
            typer.echo(json.dumps(figures))
            return
        for wire, f in figures["wires"].items():
            typer.echo(
                f"{wire}: {f['bytes']} bytes; encode p50 {1e6 * f['encode_p50_s']:.1f} us, "
                f"p99 {1e6 * f['encode_p99_s']:.1f} us; decode p50 {1e6 * f['decode_p50_s']:.1f} "
                f"us, p99 {1e6 * f['decode_p99_s']:.1f} us over {figures['calls']} scans"
            )

    @robot_app.callback()
    @with_link_options
    def robot_all(
        ctx: typer.Context,
        weights: Annotated[
            Optional_Path, typer.Option("--weights", help="Policy: .onnx or .safetensors.")
        ] = None,
        episodes: Annotated[
            Optional_Int, typer.Option("--episodes", min=1, help="The first N starts (all).")
        ] = None,
        configs: Annotated[
            Optional_Path,
            typer.Option(
                "--starts", help="JSON file of start configurations (fusion starts; shipped 100)."
            ),
        ] = None,
        out: Annotated[Optional_Path, typer.Option("--out", help="Write the record here.")] = None,
        log_dir: Annotated[
            Path, typer.Option("--log-dir", help="Each process's output, <name>.log.")
        ] = Path("runs/robot"),
        timeout_s: Annotated[
            Optional_Float, typer.Option("--timeout-s", help="Stop everything after this.")
        ] = None,
        run: RunOpt = None,
        connect: ConnectOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        link: LinkOptions = LinkOptions(),
        json_out: Annotated[bool, typer.Option("--json", help="Print the record as JSON.")] = False,
        users: Annotated[
            bool,
            typer.Option(
                "--users",
                help="Secured router (fusion deploy router --robot; needs --connect): each part "
                "logs in as its own user, sensor-<s>, policy, plant, with the password from "
                "FUSIONRL_<USER>_PASSWORD.",
            ),
        ] = False,
    ) -> None:
        """Start the router, the three sensor nodes, the policy node and the plant; run the
        episodes; stop everything; print the outcome."""
        if ctx.invoked_subcommand is not None:
            return
        if weights is None:
            typer.echo("error: --weights: give a policy (.onnx or .safetensors)", err=True)
            raise typer.Exit(2)
        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_
        )
        link.config(settings.robot)  # fail here, before any process starts
        from fusionrl.robot.inference import load_policy
        from fusionrl.robot.launch import PART_USERS, login_env, run_robot

        if users:
            try:
                if not connect:
                    raise ValueError("--users needs --connect (a router with the robot's users)")
                for user in PART_USERS:
                    login_env(user, os.environ)
            except ValueError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from exc

        try:
            load_policy(weights)
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        record_path = out or log_dir / "record.json"
        common = _forward(run=run, config=config, set=set_, **link.values())
        plant_args = _forward(episodes=episodes, starts=configs, out=record_path)
        plant_args += ["--label", Path(weights).stem]
        rc = run_robot(
            common=common,
            weights=str(weights),
            plant_args=plant_args,
            connect=connect,
            log_dir=log_dir,
            timeout_s=timeout_s,
            users=users,
        )
        if rc != 0:
            typer.echo(f"error: the plant exited with {rc} (logs in {log_dir})", err=True)
            raise typer.Exit(rc if 0 < rc < 256 else 1)
        record = json.loads(record_path.read_text())
        if json_out:
            typer.echo(json.dumps(record))
        else:
            _print_record(record, record_path)

    @robot_app.command("sensor")
    @with_link_options
    def sensor_cmd(
        sensor: Annotated[
            SensorChoice, typer.Option("--sensor", help="The lidar this node reads.")
        ],
        run: RunOpt = None,
        connect: ConnectOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        link: LinkOptions = LinkOptions(),
    ) -> None:
        """One lidar's node: frames in, scans out at 10 Hz (a corner one through its link)."""
        from fusionrl.core.spec import SENSORS
        from fusionrl.robot.sensor_node import run_sensor_node

        if sensor not in SENSORS:
            typer.echo(f"error: --sensor {sensor!r}: choose one of {', '.join(SENSORS)}", err=True)
            raise typer.Exit(2)
        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_
        )
        cfg = link.config(settings.robot)
        _logging()
        run_sensor_node(settings.zenoh, cfg, sensor=sensor)

    @robot_app.command("policy")
    @with_link_options
    def policy_cmd(
        weights: Annotated[Path, typer.Option("--weights", help="Policy: .onnx or .safetensors.")],
        run: RunOpt = None,
        connect: ConnectOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        link: LinkOptions = LinkOptions(),
    ) -> None:
        """The onboard computer: fuse what arrived each tick, run the network, publish."""
        from fusionrl.robot.policy_node import run_policy_node

        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_
        )
        cfg = link.config(settings.robot)
        _logging()
        try:
            run_policy_node(settings.zenoh, cfg, weights=str(weights))
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc

    @robot_app.command("plant")
    @with_link_options
    def plant_cmd(
        episodes: Annotated[
            Optional_Int, typer.Option("--episodes", min=1, help="The first N starts (all).")
        ] = None,
        configs: Annotated[
            Optional_Path,
            typer.Option(
                "--starts", help="JSON file of start configurations (fusion starts; shipped 100)."
            ),
        ] = None,
        out: Annotated[Optional_Path, typer.Option("--out", help="Write the record here.")] = None,
        label: Annotated[str, typer.Option("--label", help="Policy name in the record.")] = "",
        require: Annotated[
            Strs, typer.Option("--require", help="Sensor nodes to wait for (default: all three).")
        ] = None,
        run: RunOpt = None,
        connect: ConnectOpt = None,
        config: ConfigOpt = None,
        set_: SetOpt = None,
        link: LinkOptions = LinkOptions(),
    ) -> None:
        """The arena applying actions at 10 Hz from the starts of ``fusion eval``."""
        from fusionrl.core.spec import SENSORS
        from fusionrl.evaluation import EvalError, load_configs
        from fusionrl.robot.plant import PlantError, run_plant

        settings = settings_or_exit(
            config, {"zenoh": zenoh_overrides(run, connect, None)}, sets=set_
        )
        cfg = link.config(settings.robot)
        bad = [s for s in require or [] if s not in SENSORS]
        if bad:
            typer.echo(f"error: --require {bad}: choose from {', '.join(SENSORS)}", err=True)
            raise typer.Exit(2)
        try:
            starts = load_configs(configs)
        except EvalError as exc:
            typer.echo(f"error: --starts: {exc}", err=True)
            raise typer.Exit(2) from exc
        if episodes is not None:
            if episodes > len(starts):
                typer.echo(f"error: --episodes {episodes} exceeds {len(starts)} starts", err=True)
                raise typer.Exit(2)
            starts = starts[:episodes]
        _logging()
        try:
            record = run_plant(
                settings.zenoh,
                settings.arena,
                cfg,
                configs=starts,
                out=out,
                label=label,
                require=tuple(require) if require else SENSORS,
            )
        except PlantError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from exc
        if record.get("episodes", 0) < len(starts):
            raise typer.Exit(1)  # stopped before the end


def _register_table(robot_app: typer.Typer) -> None:
    @robot_app.command("table")
    def table_cmd(
        weights: Annotated[
            list[Path],
            typer.Option("--weights", help="A policy (.onnx or .safetensors; repeatable)."),
        ],
        out_dir: Annotated[Path, typer.Option("--out-dir", help="Records and table.md.")],
        conditions: Annotated[
            Optional_Str,
            typer.Option("--conditions", help="Comma-separated link conditions (all)."),
        ] = None,
        episodes: Annotated[
            Optional_Int, typer.Option("--episodes", min=1, help="The first N starts (all).")
        ] = None,
        lockstep: Annotated[
            bool, typer.Option("--lockstep/--realtime", help="Mode of every run.")
        ] = True,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the link models.")] = 0,
        log_dir: Annotated[
            Path, typer.Option("--log-dir", help="Each run's process output.")
        ] = Path("runs/robot/table"),
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the table as one JSON object.")
        ] = False,
    ) -> None:
        """Policies x corner-link conditions through the robot side; writes table.md."""
        from fusionrl.robot.table import CONDITIONS, run_table, table_cells

        conds = list(CONDITIONS) if conditions is None else conditions.split(",")
        bad = [c for c in conds if c not in CONDITIONS]
        if bad:
            typer.echo(f"error: --conditions {bad}: known {', '.join(CONDITIONS)}", err=True)
            raise typer.Exit(2)
        missing = [str(w) for w in weights if not w.is_file()]
        if missing:
            typer.echo(f"error: weights: no such file {missing}", err=True)
            raise typer.Exit(2)
        try:
            table = run_table(
                weights=weights,
                conditions=conds,
                episodes=episodes,
                out_dir=out_dir,
                lockstep=lockstep,
                seed=seed,
                log_dir=log_dir,
            )
        except RuntimeError as exc:  # a cell's run failed: say which, and where its logs are
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from exc
        if json_out:
            data = table_cells(out_dir, [w.stem for w in weights], conds)
            typer.echo(json.dumps({"table": str(table), **data}))
            return
        typer.echo(table.read_text())


def _register_trace(robot_app: typer.Typer) -> None:
    @robot_app.command("trace")
    def trace_cmd(
        path: Annotated[Path, typer.Argument(help="A tick trace (robot.trace_path).")],
        json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    ) -> None:
        """Where a real-time run's ticks spent their time (the policy node's trace, written with
        --set robot.trace_path=FILE), and the deadline rules replayed on the same arrivals."""
        from fusionrl.robot.trace import compare_rules, read_trace, summarize_ticks

        try:
            head, ticks = read_trace(path)
        except (OSError, ValueError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        summary = summarize_ticks(ticks)
        rules = compare_rules(ticks, head)
        if json_out:
            typer.echo(json.dumps({"summary": summary, "rules": rules}))
            return

        def ms(q: dict[str, Any], key: str) -> str:
            return "-" if q[key] is None else f"{1000 * q[key]:.1f}"

        typer.echo(
            f"{summary['ticks']} ticks with scans ({summary['ticks_without_scans']} "
            "without): ms after the tick opened, p50 / p99 / max"
        )
        for name in ("first_scan_s", "wait_after_first_s", "decided_s"):
            q = summary[name]
            typer.echo(f"  {name[:-2]:<18} {ms(q, 'p50')} / {ms(q, 'p99')} / {ms(q, 'max')}")
        typer.echo("what ended the wait:")
        for what, q in summary["ended_by"].items():
            typer.echo(
                f"  {what:<18} {q['ticks']:>5} ticks, decided at {ms(q, 'p50')} / "
                f"{ms(q, 'p99')} / {ms(q, 'max')}"
            )
        for name, s in summary["sensors"].items():
            typer.echo(
                f"  {name:<8} arrived {s['arrival_s']['n']}, lost {s['lost']}, late "
                f"{s['late']}; arrival {ms(s['arrival_s'], 'p50')} / "
                f"{ms(s['arrival_s'], 'p99')} ms"
            )
        typer.echo("the rules on these arrivals: decided at p50 / p90 / p99 ms, late scans")
        for name, r in rules.items():
            d = r["decided_s"]
            late = ", ".join(f"{s} {n}" for s, n in r["late"].items())
            typer.echo(f"  {name:<12} {ms(d, 'p50')} / {ms(d, 'p90')} / {ms(d, 'p99')}; {late}")


def _register_crosscheck(robot_app: typer.Typer) -> None:
    @robot_app.command("crosscheck")
    def crosscheck_cmd(
        weights: Annotated[Path, typer.Option("--weights", help="A weights file (safetensors).")],
        loss: Annotated[
            float,
            typer.Option(
                "--loss-p", min=0.0, max=1.0, help="Per-step chance that each corner scan is lost."
            ),
        ] = 0.3,
        seeds: Annotated[
            int,
            typer.Option("--seed-count", min=1, help="How many seeds of the loss: 0 to N-1."),
        ] = 3,
    ) -> None:
        """The independent-loss cells of ``fusion robot table`` without the robot side: the
        shipped starts through fusion eval's rollout with corners dropped per step."""
        from fusionrl.robot.table import crosscheck

        for seed, s in enumerate(crosscheck(weights, loss=loss, seeds=seeds)):
            typer.echo(
                f"{weights.stem}, loss {loss:.0%}, seed {seed}: success {s['success_rate']:.0%}"
                f", within 10 cm {s['within_10cm']:.0%}, median return {s['median_return']:.2f}"
            )


def _print_record(record: dict[str, Any], path: Path) -> None:
    s = record["summary"]
    rb = record["robot"]
    lat, inf = rb["latency_s"], rb["inference_s"]

    def ms(v: Any) -> str:
        return "-" if v is None else f"{1000 * v:.1f} ms"

    typer.echo(
        f"{record['policy']} · {rb['mode']} · {int(s['episodes'])} starts: success "
        f"{s['success_rate']:.0%}, within 10 cm {s['within_10cm']:.0%}, median return "
        f"{s['median_return']:.2f}"
    )
    typer.echo(
        f"capture -> action at the plant p50 {ms(lat['p50'])}, p99 {ms(lat['p99'])}; "
        f"inference p50 {ms(inf['p50'])}, p99 {ms(inf['p99'])}; missed actions "
        f"{rb['missed_actions']}, stalled episodes {rb['stalled_episodes']}; sensors present "
        + ", ".join(f"{p:.0%}" for p in rb["present_share"] if p is not None)
    )
    typer.echo(f"record: {path}")
