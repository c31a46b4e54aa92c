"""Key expressions of the wire contract (docs/architecture.md, "Key expressions").

Every key lives under ``fusion/<run>/``. Build keys here, never by hand elsewhere, so that a
rename is one edit and a typo is impossible.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROLES = (
    "router",
    "replay",
    "learner",
    "actor",
    "evaluator",
    "monitor",
    "supervisor",
    "sensor",
    "policy",
    "plant",  # the robot side (fusionrl/robot/, docs/robot.md)
)

_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_name(value: str, *, what: str) -> str:
    """Reject names that would break a key expression (``/``, ``*``, ``$``, ``#``, ``?``...)."""
    if not _NAME.match(value):
        raise ValueError(
            f"{what} {value!r} is not a valid name: use 1-64 characters from A-Z a-z 0-9 _ . -"
        )
    return value


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run."""

    run: str = "default"

    def __post_init__(self) -> None:
        check_name(self.run, what="run")

    @property
    def prefix(self) -> str:
        return f"fusion/{self.run}"

    def experience(self, actor_id: str) -> str:
        return f"{self.prefix}/experience/{check_name(actor_id, what='actor id')}"

    @property
    def experience_all(self) -> str:
        return f"{self.prefix}/experience/**"

    @property
    def replay_sample(self) -> str:
        return f"{self.prefix}/replay/sample"

    @property
    def replay_info(self) -> str:
        return f"{self.prefix}/replay/info"

    @property
    def replay_priorities(self) -> str:
        """Learner -> prioritized replay: new |TD| of sampled transitions (KIND_PRIORITIES)."""
        return f"{self.prefix}/replay/priorities"

    def replay_ack(self, actor_id: str) -> str:
        """Replay -> actor: which of its experience messages the replay holds (KIND_ACK).
        Not under ``experience/``: the replay subscribes to ``experience/**``."""
        return f"{self.prefix}/replay/ack/{check_name(actor_id, what='actor id')}"

    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights"

    @property
    def weights_latest(self) -> str:
        return f"{self.prefix}/weights/latest"

    def stats(self, role: str, ident: str) -> str:
        return f"{self.prefix}/stats/{role}/{check_name(ident, what='id')}"

    @property
    def stats_all(self) -> str:
        return f"{self.prefix}/stats/**"

    def alive(self, role: str, ident: str) -> str:
        return f"{self.prefix}/alive/{role}/{check_name(ident, what='id')}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    @property
    def control_actors(self) -> str:
        return f"{self.prefix}/control/actors"

    # --- the robot side (fusionrl/robot/, docs/robot.md) ------------------------------------------
    def robot_frame(self, sensor: str) -> str:
        """Plant -> sensor node: the raw frames of one lidar (the simulator's stand-in for the
        device's USB port; a node on real hardware reads its Hokuyo instead)."""
        return f"{self.prefix}/robot/frame/{check_name(sensor, what='sensor')}"

    def robot_scan(self, sensor: str) -> str:
        """Sensor node -> policy node: one lidar's scans, after the link (fusionrl.robot.scan
        format)."""
        return f"{self.prefix}/robot/scan/{check_name(sensor, what='sensor')}"

    @property
    def robot_scan_all(self) -> str:
        return f"{self.prefix}/robot/scan/*"

    def robot_clock(self, sensor: str) -> str:
        """Lock-step mode only: a sensor node's mark that it has handled tick t."""
        return f"{self.prefix}/robot/clock/{check_name(sensor, what='sensor')}"

    @property
    def robot_clock_all(self) -> str:
        return f"{self.prefix}/robot/clock/*"

    @property
    def robot_action(self) -> str:
        """Policy node -> plant: the action chosen at each tick."""
        return f"{self.prefix}/robot/action"

    @property
    def robot_episode(self) -> str:
        """Plant -> anyone: one JSON report per finished episode."""
        return f"{self.prefix}/robot/episode"

    def parse_role_id(self, key: str) -> tuple[str, str]:
        """``fusion/<run>/stats/<role>/<id>`` (or ``alive/...``) -> ``(role, id)``."""
        parts = key.split("/")
        if len(parts) != 5 or parts[0] != "fusion" or parts[1] != self.run:
            raise ValueError(f"not a stats or alive key of run {self.run!r}: {key!r}")
        return parts[3], parts[4]
