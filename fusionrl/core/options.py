"""The options every command shares (``--run``, ``--connect``, ``--listen``, ``--config``,
``--set``, ``--json``, ``--device``) and the one way a command turns them into
:class:`fusionrl.core.config.Settings`.

Core: each role's ``cli.py`` and the application's commands import these; this module imports
no role. A bad value fails here, naming the field, before anything starts.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, get_args

import typer

from fusionrl.core.action_rule import ACTION_RULES
from fusionrl.core.config import ConfigError, Settings, load_settings, parse_setting_value
from fusionrl.core.config.arena import ArenaConfig
from fusionrl.core.config.presets import PRESETS, merge_sections
from fusionrl.core.spec import ALL_ARCHITECTURES, SENSOR_SETS


def choices(name: str, values: Iterable[str]) -> type[StrEnum]:
    """An Enum of ``values`` (each member's name and value the string itself) for an option:
    typer lists the values in ``--help``, completes them in a shell and refuses any other value,
    naming the option and listing them. Derived from the project's one list of each (the Table I
    names, the presets, the sensor sets), never copied by hand."""
    return StrEnum(name, {v: v for v in values})  # type: ignore[return-value]


def value(choice: Any) -> Any:
    """The plain string of a choice (``None`` and plain values as they are), for the settings and
    for a child's command line."""
    return choice.value if isinstance(choice, StrEnum) else choice


if TYPE_CHECKING:  # to mypy, a choice is the string it holds
    from typing import TypeAlias

    Architecture: TypeAlias = str
    ArchitectureOrAll: TypeAlias = str
    Preset: TypeAlias = str
    SensorSet: TypeAlias = str
    Backend: TypeAlias = str
    Rule: TypeAlias = str
else:
    # The seven Q-networks of Table I and the variants: the names fusionrl.models.networks builds
    # (its registry is keyed by fusionrl.core.spec.ALL_ARCHITECTURES;
    # tests/unit/test_cli_vocabulary.py holds the two equal).
    Architecture = choices("Architecture", ALL_ARCHITECTURES)
    # fusion sweep --architecture: any of them, or all (Table I's seven)
    ArchitectureOrAll = choices("ArchitectureOrAll", (*ALL_ARCHITECTURES, "all"))
    Preset = choices("Preset", PRESETS)  # fusionrl.core.config.presets
    SensorSet = choices("SensorSet", SENSOR_SETS)  # Fig. 5's sets, most sensors first
    Backend = choices("Backend", get_args(ArenaConfig.model_fields["backend"].annotation))
    # --rule: auto (the rule the weights record, else greedy) or one of the action rules
    Rule = Literal[("auto", *ACTION_RULES)]
# Where a network runs: auto (CUDA when present), cpu, cuda (learner.device's values).
Device = Literal["auto", "cpu", "cuda"]
DEVICES: tuple[str, ...] = get_args(Device)

RunOpt = Annotated[str | None, typer.Option("--run", help="Run name (keys under fusion/<run>/).")]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="Endpoint to connect to (repeatable).")
]
ListenOpt = Annotated[list[str] | None, typer.Option("--listen", help="Endpoint to listen on.")]
ConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", help="TOML file of settings, one table per section (learner, ...)."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="SECTION.FIELD=VALUE",
        help="One setting, e.g. learner.gamma=0.97 (repeatable): over the preset, --config and "
        "FUSION_* variables, under this command's own options; the value is JSON where it "
        "parses, else a string.",
    ),
]
DeviceOpt = Annotated[
    Device | None,
    typer.Option("--device", help="Where the network runs: auto (CUDA when present), cpu, cuda."),
]
PresetOpt = Annotated[
    Preset | None,
    typer.Option(
        "--preset",
        help="Base settings: local (the default, the quick run), quality (more updates, "
        "docs/learning.md) or paper (the paper's budget).",
    ),
]
RuleOpt = Annotated[
    Rule,
    typer.Option(
        "--rule",
        help="How a network's Q-values become an action (fusionrl.core.action_rule): greedy "
        "(the paper's argmax), no-undo (the argmax among the moves that do not undo the last "
        "one) or no-loop (no-undo, nor a move just blocked or a grip just failed); auto: the "
        "rule the weights file records, greedy where it records none. A rule other than greedy "
        "names the rows MODEL+RULE.",
    ),
]
StartsOpt = Annotated[
    Path | None,
    typer.Option(
        "--starts",
        help="JSON file of start configurations (fusion starts; default: the shipped 100).",
    ),
]
SeedOpt = Annotated[
    int | None,
    typer.Option(
        "--seed",
        min=0,
        help="Run seed: the actors', learner's, replay's and evaluator's seeds are derived from "
        "it (fusionrl.core.config.seeds); default: the settings' own.",
    ),
]


def zenoh_overrides(
    run: str | None, connect: list[str] | None, listen: list[str] | None
) -> dict[str, Any]:
    return {
        "run": run,
        "connect": tuple(connect) if connect else None,
        "listen": tuple(listen) if listen else None,
    }


def local_router_port(listen: list[str] | None) -> int | None:
    """The port of ``--listen tcp/127.0.0.1:PORT`` for a local router (None: not given).

    The local router listens on loopback only, so another host (or a second endpoint) is
    refused rather than silently replaced by 127.0.0.1."""
    if not listen:
        return None
    host, _, port = listen[0].removeprefix("tcp/").rpartition(":")
    if len(listen) > 1 or not listen[0].startswith("tcp/") or host not in _LOOPBACK:
        typer.echo(
            f"error: --listen {' '.join(listen)!r}: the local router listens on loopback only; "
            "give one tcp/127.0.0.1:PORT (other machines: docs/cluster.md)",
            err=True,
        )
        raise typer.Exit(2)
    if not port.isdigit():
        typer.echo(f"error: --listen {listen[0]!r}: expected tcp/127.0.0.1:PORT", err=True)
        raise typer.Exit(2)
    return int(port)


_LOOPBACK = ("127.0.0.1", "localhost")


def parse_sets(items: list[str] | None) -> dict[str, dict[str, Any]]:
    """``--set section.field=value`` items as overrides by section; :class:`ConfigError`
    naming the item when one is not of that form (an unknown section or field, or a bad value,
    fails in :func:`fusionrl.core.config.load_settings`, naming the field)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        name, eq, raw = item.partition("=")
        section, dot, fld = name.strip().partition(".")
        if not eq or not dot or not section or not fld or "." in fld:
            raise ConfigError(
                f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. learner.gamma=0.97"
            )
        out.setdefault(section, {})[fld] = parse_setting_value(raw)
    return out


def settings_or_exit(
    config: Path | None,
    overrides: dict[str, dict[str, Any]] | None = None,
    *,
    preset: str | None = None,
    sets: list[str] | None = None,
) -> Settings:
    """Load settings (defaults < preset < ``config`` < FUSION_* < ``sets`` < ``overrides``, the
    command's own options); on a bad value print which field and exit 2 before anything
    starts."""
    try:
        given = {
            s: {f: v for f, v in d.items() if v is not None} for s, d in (overrides or {}).items()
        }
        return load_settings(config, merge_sections(parse_sets(sets), given), preset=preset)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
