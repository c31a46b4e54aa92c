"""The task's fixed numbers (paper Sec. III and V, Table I), one definition each.

Every role reads them from here: the arena (actions, sensors, beams), the wire (shapes it
checks), the networks (input and output sizes), evaluation and the learner (the published
weights file's name).
"""

from __future__ import annotations

from typing import Final, Literal, get_args

__all__ = [
    "ACTIONS",
    "ALL_ARCHITECTURES",
    "ARCHITECTURES",
    "AnyArchitecture",
    "Architecture",
    "BEST_POLICY_FILE",
    "GRIP",
    "NUM_ACTIONS",
    "NUM_BEAMS",
    "NUM_SENSORS",
    "POLICY_FILE",
    "PREV_ACTIONS",
    "PREV_ACTION_ARCHITECTURES",
    "PREV_NONE",
    "VARIANT_ARCHITECTURES",
    "SENSORS",
    "UNDOES",
]

# Sensors in the observation's order: the robot's own lidar, then the two corner lidars.
SENSORS: Final = ("robot", "corner1", "corner2")
NUM_SENSORS: Final = len(SENSORS)
NUM_BEAMS: Final = 128  # Sec. V: "limit the resolution ... to 128 scan points"

# The sensor sets an evaluation runs with (Fig. 5: all sensors, or the robot's lidar alone; and
# each corner beside the robot), from most to fewest sensors; each keeps (robot, corner 1,
# corner 2) in the observation's sensor order.
SensorSet = Literal["all", "robot+corner1", "robot+corner2", "robot"]
SENSOR_SETS: Final[dict[str, tuple[bool, bool, bool]]] = dict(
    zip(
        get_args(SensorSet),
        ((True, True, True), (True, True, False), (True, False, True), (True, False, False)),
        strict=True,
    )
)

# The seven discrete actions of Sec. V, in the networks' output order.
ACTIONS: Final = ("forward", "backward", "left", "right", "rotate_cw", "rotate_ccw", "grip")
NUM_ACTIONS: Final = len(ACTIONS)
GRIP: Final = ACTIONS.index("grip")
# The move that undoes each action: translations (6 cm in the body frame) and turns (10 degrees
# about the base's centre) are exact inverses in pairs, so an action followed by its undo returns
# the robot to the pose it left (unless a collision stopped one of them). Grip undoes nothing.
UNDOES: Final[tuple[int | None, ...]] = (1, 0, 3, 2, 5, 4, None)

# The seven Q-networks of Table I, in its order: the one list of names in the project.
Architecture = Literal[
    "single", "early-small", "early-large", "late-concat", "late-conv", "late-acc", "acc-dp"
]
ARCHITECTURES: Final[tuple[str, ...]] = get_args(Architecture)
# Networks beside Table I's, for recipes of our own (never part of the reproduction):
# late-acc-prev and single-prev are Late (acc) and Single whose fc1 also reads the previous
# action (docs/models.md).
VariantArchitecture = Literal["late-acc-prev", "single-prev"]
VARIANT_ARCHITECTURES: Final[tuple[str, ...]] = get_args(VariantArchitecture)
AnyArchitecture = Literal[Architecture, VariantArchitecture]
ALL_ARCHITECTURES: Final[tuple[str, ...]] = (*ARCHITECTURES, *VARIANT_ARCHITECTURES)

# The previous action as an input (a variant's, VARIANT_ARCHITECTURES): the action taken just
# before a state in its episode, 0..6, or PREV_NONE for an episode's first state; a network
# reads it one-hot over PREV_ACTIONS entries.
PREV_NONE: Final = NUM_ACTIONS
PREV_ACTIONS: Final = NUM_ACTIONS + 1
# The architectures that read it (the rest of the system carries it only for them).
PREV_ACTION_ARCHITECTURES: Final[tuple[str, ...]] = ("late-acc-prev", "single-prev")

# The newest published weights of a run, in its checkpoint folder (safetensors), and the weights
# the evaluator scored best (the run's policy when an evaluator ran).
POLICY_FILE: Final = "policy.safetensors"
BEST_POLICY_FILE: Final = "best.safetensors"
