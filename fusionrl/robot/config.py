"""The robot side's settings: the loop's timing and one link model per corner lidar.

One frozen model, :class:`RobotConfig`, built inside each command from its options
(:func:`parse_links` turns ``--loss corner1=0.3`` and friends into :class:`LinkConfig`). A bad
value fails at start with :class:`fusionrl.core.config.ConfigError` naming the field
(``robot.links.corner1.loss``) and the option it came from.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any, Literal

from pydantic import Field, ValidationError, ValidationInfo, field_validator, model_validator

from fusionrl.core.action_rule import ActionRule
from fusionrl.core.config import ConfigError
from fusionrl.core.config.base import RoleConfig
from fusionrl.core.spec import SENSORS
from fusionrl.robot.deadline import (
    DEFAULT_FLOOR_S,
    DEFAULT_MARGIN_S,
    DEFAULT_QUANTILE,
    DEFAULT_SILENT_TICKS,
    DEFAULT_WINDOW,
    DEFAULT_WORTH,
)

__all__ = [
    "CORNERS",
    "LINK_OPTIONS",
    "ROS_DOMAIN_MAX",
    "LinkConfig",
    "RobotConfig",
    "build_config",
    "parse_links",
    "ros_domain_default",
    "ros_domain_from_env",
]

# The lidars that reach the robot over WiFi (Sec. III: each on a Raspberry Pi); the robot's
# own lidar is wired to the onboard computer and has no link.
CORNERS = SENSORS[1:]

# The highest ROS domain: ROS 2's limit for its default RMW (DDS derives its UDP ports from the
# domain); rmw_zenoh puts the domain in its keys, and this side keeps ROS 2's range.
ROS_DOMAIN_MAX = 232


class LinkConfig(RoleConfig):
    """One corner lidar's WiFi link (fusionrl.robot.link.Link): loss, bursts, delay, jitter,
    outages."""

    loss: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Probability that a scan is lost (independent, the "
        "Gilbert-Elliott model's good state).",
    )
    burst_enter_p: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Gilbert-Elliott: per scan, probability of going from the good state to "
        "the bad one (0: no bursts).",
    )
    burst_exit_p: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="Gilbert-Elliott: per scan, probability of leaving the bad state (mean "
        "burst 1/p scans).",
    )
    burst_loss: float = Field(
        1.0, ge=0.0, le=1.0, description="Probability that a scan is lost in the bad state."
    )
    delay_s: float = Field(0.0, ge=0.0, le=5.0, description="Fixed one-way delay (s).")
    jitter_s: float = Field(
        0.0, ge=0.0, le=5.0, description="Mean of an exponential extra delay per scan (s)."
    )
    outage_every_s: float = Field(
        0.0, ge=0.0, description="Mean time between outage starts (s, exponential); 0: none."
    )
    outage_s: float = Field(0.0, ge=0.0, description="Length of each outage (s).")

    @model_validator(mode="after")
    def _outage_pair(self) -> LinkConfig:
        if (self.outage_every_s > 0) != (self.outage_s > 0):
            raise ValueError("outage_every_s and outage_s must be given together (both > 0)")
        return self

    @property
    def perfect(self) -> bool:
        return self == LinkConfig()


class RobotConfig(RoleConfig):
    """Timing of the loop (Sec. V: the lidars and the simulator run at 100 ms) and the links."""

    tick_s: float = Field(0.1, gt=0.0, le=10.0, description="Control period (s): 10 Hz.")
    wait_s: float = Field(
        0.05,
        ge=0.0,
        description="How long after a tick opens the policy node waits for that tick's scans "
        "before it decides with what it has (s).",
    )
    deadline: Literal["adaptive", "fixed"] = Field(
        "adaptive",
        description="Real time: how long a tick waits for each lidar's scan. adaptive: that "
        "link's own deadline after the tick's first scan, learned from its recent arrivals "
        "(fusionrl/robot/deadline.py: their deadline_quantile plus deadline_margin_s, at least "
        "deadline_floor_s, at most wait_s after the opening; a lidar silent for "
        "deadline_silent_ticks is not waited for), so a lost scan costs a few milliseconds "
        "and not wait_s; fixed: wait_s for every lidar. Lock-step does not use it.",
    )
    deadline_quantile: float = Field(
        DEFAULT_QUANTILE,
        gt=0.5,
        le=1.0,
        description="Adaptive deadline: the quantile of a link's recent arrivals after "
        "their tick's first scan that it waits for.",
    )
    deadline_margin_s: float = Field(
        DEFAULT_MARGIN_S,
        ge=0.0,
        le=1.0,
        description="Adaptive deadline: added to the quantile (s).",
    )
    deadline_floor_s: float = Field(
        DEFAULT_FLOOR_S,
        ge=0.0,
        le=1.0,
        description="Adaptive deadline: the shortest a link is waited for after the tick's "
        "first scan (s).",
    )
    deadline_silent_ticks: int = Field(
        DEFAULT_SILENT_TICKS,
        ge=1,
        le=100_000,
        description="Adaptive deadline: a lidar that sent no scan of this many ticks is not "
        "waited for until it sends again.",
    )
    deadline_worth: float = Field(
        DEFAULT_WORTH,
        ge=0.0,
        lt=1.0,
        description="Adaptive deadline: a missing scan is waited for while the chance that it "
        "still comes is at least this, from the link's learned loss and its arrivals "
        "(fusionrl/robot/"
        "deadline.py, Loss): on a lossy link a lower quantile than deadline_quantile, on a "
        "lossless one the same. 0: deadline_quantile on every link.",
    )
    deadline_window: int = Field(
        DEFAULT_WINDOW,
        ge=10,
        le=100_000,
        description="Adaptive deadline: how many recent scans of a link the quantile is taken "
        "over.",
    )
    trace_path: str = Field(
        "",
        description="Real time: the policy node writes every tick's scan arrivals, deadlines "
        "and decision time to this file, one JSON line a tick "
        "(fusionrl/robot/trace.py; fusion robot "
        "trace reads it). Empty: no trace.",
    )
    max_age_s: float = Field(
        0.1,
        gt=0.0,
        description="A scan captured longer ago than this when the policy decides is absent "
        "(present = False, zeros).",
    )
    lockstep: bool = Field(
        False,
        description="Lock-step: the plant steps when the action of tick t arrives, on a virtual "
        "clock (t x tick_s), without sleeping; otherwise every process keeps wall-clock time.",
    )
    seed: int = Field(0, ge=0, description="Seed of the link models (each sensor its own).")
    action_rule: ActionRule | None = Field(
        None,
        description="How the policy node turns Q-values into an action: greedy (argmax, the "
        "paper's) or no-undo (the argmax among the moves that do not undo the last one, "
        "fusionrl.core.action_rule.choose; its memory is cleared at each episode the plant "
        "reports). None (the default): the rule the policy file records (the weights' "
        "action_rule metadata, the ONNX model's action_rule metadata prop), else greedy.",
    )
    action_timeout_s: float = Field(
        10.0,
        gt=0.0,
        description="The plant stops an episode as stalled after this long without an action (s).",
    )
    stats_period_s: float = Field(1.0, gt=0.0, description="Period of stats records (s).")
    wire: Literal["fusion", "ros2"] = Field(
        "fusion",
        description="What the sensor and policy nodes speak: our own scan and action messages "
        "(fusionrl/robot/scan.py), or ROS 2 topics the way rmw_zenoh carries them "
        "(fusionrl/robot/ros/: "
        "LaserScan in, Twist and the action out).",
    )
    plant_input: Literal["action", "cmd_vel"] = Field(
        "action",
        description="Where the plant takes its commands: the policy node's robot/action "
        "message, or (wire ros2) the Twist on /cmd_vel with the grip from /robot/action, as a "
        "real base and arm would (fusionrl/robot/ros/commands.py).",
    )
    ros_domain_id: int = Field(
        0,
        ge=0,
        le=ROS_DOMAIN_MAX,
        description="The ROS domain of the ROS 2 topics (wire ros2); unset, the environment's "
        "ROS_DOMAIN_ID, else 0.",
    )
    links: dict[str, LinkConfig] = Field(
        default_factory=lambda: {c: LinkConfig() for c in CORNERS},
        description="The link model of each corner lidar.",
    )

    @field_validator("plant_input")
    @classmethod
    def _cmd_vel_needs_ros(cls, value: str, info: ValidationInfo) -> str:
        if value == "cmd_vel" and info.data.get("wire") != "ros2":
            raise ValueError("'cmd_vel' needs wire 'ros2' (only it says /cmd_vel)")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> RobotConfig:
        if self.wait_s >= self.tick_s:
            raise ValueError(f"wait_s ({self.wait_s}) must be shorter than tick_s ({self.tick_s})")
        if set(self.links) != set(CORNERS):
            raise ValueError(f"links: need exactly {CORNERS}, got {sorted(self.links)}")
        return self


# option name -> the LinkConfig fields its value sets, in order (VALUE or A:B)
LINK_OPTIONS: dict[str, tuple[str, ...]] = {
    "loss": ("loss",),
    "burst": ("burst_enter_p", "burst_exit_p"),
    "delay": ("delay_s",),
    "jitter": ("jitter_s",),
    "outage": ("outage_every_s", "outage_s"),
}


def parse_links(options: dict[str, Iterable[str]]) -> dict[str, dict[str, Any]]:
    """``{"loss": ["corner1=0.3"], "outage": ["corners=7:3"]}`` -> ``{corner: {field: value}}``.

    ``corners`` names both corner lidars; the robot's lidar is wired and has no link.
    """
    out: dict[str, dict[str, Any]] = {c: {} for c in CORNERS}
    for option, items in options.items():
        fields = LINK_OPTIONS[option]
        for item in items:
            name, sep, value = item.partition("=")
            if not sep:
                raise ConfigError(f"--{option} {item!r}: expected SENSOR=VALUE, e.g. corner1=0.3")
            if name == SENSORS[0]:
                raise ConfigError(
                    f"--{option} {item!r}: the robot's lidar is wired, it has no link"
                )
            if name not in (*CORNERS, "corners"):
                raise ConfigError(
                    f"--{option} {item!r}: sensor must be one of {', '.join(CORNERS)} or corners"
                )
            parts = value.split(":")
            if len(parts) != len(fields):
                shape = ":".join(f.upper() for f in fields)
                raise ConfigError(f"--{option} {item!r}: expected {name}={shape}")
            try:
                numbers = [float(p) for p in parts]
            except ValueError:
                raise ConfigError(f"--{option} {item!r}: {value!r} is not a number") from None
            for corner in CORNERS if name == "corners" else (name,):
                out[corner].update(zip(fields, numbers, strict=True))
    return out


def build_config(
    values: dict[str, Any], links: dict[str, dict[str, Any]] | None = None
) -> RobotConfig:
    """Validate into :class:`RobotConfig`; a bad value raises ConfigError naming the field."""
    body = {k: v for k, v in values.items() if v is not None}
    if links is not None:
        body["links"] = links
    try:
        return RobotConfig(**body)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = ".".join(["robot", *(str(p) for p in err["loc"])])
            msg = str(err["msg"]).removeprefix("Value error, ")
            shown = err.get("input")
            lines.append(f"{loc}: {msg}" + ("" if isinstance(shown, dict) else f" (got {shown!r})"))
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(lines)) from exc


def ros_domain_from_env(environ: Mapping[str, str]) -> int | None:
    """``ROS_DOMAIN_ID`` as ROS 2 reads it: unset or empty is None (the default domain), else a
    whole number in 0..232; anything else raises ConfigError naming the variable."""
    raw = environ.get("ROS_DOMAIN_ID")
    if raw is None or not raw.strip():
        return None
    if not re.fullmatch(r"[0-9]+", raw.strip()):
        raise ConfigError(
            f"ROS_DOMAIN_ID: {raw!r} is not a whole number (a ROS domain, 0..{ROS_DOMAIN_MAX})"
        )
    value = int(raw.strip())
    if value > ROS_DOMAIN_MAX:
        raise ConfigError(f"ROS_DOMAIN_ID: {value} is not in 0..{ROS_DOMAIN_MAX}")
    return value


def ros_domain_default(values: dict[str, Any], environ: Mapping[str, str]) -> dict[str, Any]:
    """``values`` (the robot settings, options over the [robot] section) with ``ros_domain_id``
    from ``ROS_DOMAIN_ID`` where they give none and speak ROS 2 (``wire`` ros2): the option and
    the settings override the variable, and the fusion wire ignores it."""
    if values.get("ros_domain_id") is not None or values.get("wire") != "ros2":
        return values
    domain = ros_domain_from_env(environ)
    return values if domain is None else {**values, "ros_domain_id": domain}
