"""What a base makes of the policy's ROS 2 commands, pure (no zenoh, no clock of its own).

The plant with ``robot.plant_input = "cmd_vel"`` drives the arena from ``/cmd_vel`` as a real
base would, and grips from ``/robot/action`` as the arm's controller would:

- a Twist that is one of the arena's six motions (:data:`fusionrl.robot.ros.topics.ACTION_TWISTS`,
each
  component within :data:`TWIST_TOLERANCE`) is that motion;
- a zero Twist is the base standing still. It is a grip when the ``/robot/action`` of the same
  publisher and sequence number says 6: the policy node numbers its two publishers together
  (one Twist and one action per tick, both from 1), so the pair names one decision. A zero
  Twist whose action never comes, or says anything else (the zero Twist a stopping node
  sends), leaves the robot where it stands;
- any other Twist is refused (``bad_twist``): the arena moves in its six steps only, and a base
  must not guess at a command it cannot carry out. A sample that is no Twist or UInt8, or
  without a valid attachment, is refused by its reason as the policy node refuses a scan.

:class:`CommandBook` keeps the Twists in arrival order and the actions by (epoch, seq); the
plant takes the next one (lock-step: one decision per tick) or the newest since a time (real
time: the command that answered the tick).
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

from fusionrl.core.spec import ACTIONS
from fusionrl.robot.ros.cdr import CdrError, TwistMsg, decode_twist, decode_uint8
from fusionrl.robot.ros.names import AttachmentError, decode_attachment
from fusionrl.robot.ros.topics import ACTION_TWISTS

__all__ = ["GRIP", "TWIST_TOLERANCE", "BaseCommand", "CommandBook", "motion_of_twist"]

GRIP = ACTIONS.index("grip")
# a Twist's components are f64 on the wire: ours arrive bit for bit, a foreign controller's
# within a rounding of the table's values
TWIST_TOLERANCE = 1e-6
_ZERO = TwistMsg()


def _close(a: TwistMsg, b: TwistMsg) -> bool:
    return all(
        abs(x - y) <= TWIST_TOLERANCE
        for x, y in zip(
            (a.linear_x, a.linear_y, a.linear_z, a.angular_x, a.angular_y, a.angular_z),
            (b.linear_x, b.linear_y, b.linear_z, b.angular_x, b.angular_y, b.angular_z),
            strict=True,
        )
    )


def motion_of_twist(twist: TwistMsg) -> int | None:
    """The arena's motion a Twist commands (0..5), None for a zero Twist; ValueError for any
    other velocity."""
    if _close(twist, _ZERO):
        return None
    for action, known in enumerate(ACTION_TWISTS):
        if action != GRIP and _close(twist, known):
            return action
    raise ValueError(f"no arena motion has the velocity {twist}")


@dataclass(frozen=True)
class BaseCommand:
    """One decision as the base carries it out: ``action`` is a motion, GRIP, or None (stand)."""

    action: int | None
    arrival_s: float
    epoch: int
    seq: int


class CommandBook:
    """The base's inbox: Twists in arrival order, grips by (epoch, seq), refusals by reason."""

    def __init__(self, *, keep: int = 256) -> None:
        self._twists: deque[tuple[int, int, int | None, float]] = deque(maxlen=keep)
        self._actions: dict[tuple[int, int], int] = {}
        self._keep = keep
        self.rejected: Counter[str] = Counter()  # "<topic>.<reason>"

    def on_twist(self, payload: bytes, attachment: bytes | None, *, arrival_s: float) -> bool:
        """Take one ``/cmd_vel`` sample; False (counted) when it is refused."""
        try:
            att = decode_attachment(attachment)
            motion = motion_of_twist(decode_twist(payload))
        except (AttachmentError, CdrError) as exc:
            self.rejected[f"cmd_vel.{exc.reason}"] += 1
            return False
        except ValueError:
            self.rejected["cmd_vel.bad_twist"] += 1
            return False
        self._twists.append((att.epoch, att.sequence_number, motion, arrival_s))
        return True

    def on_action(self, payload: bytes, attachment: bytes | None) -> bool:
        """Take one ``/robot/action`` sample; False (counted) when it is refused."""
        try:
            att = decode_attachment(attachment)
            action = decode_uint8(payload)
        except (AttachmentError, CdrError) as exc:
            self.rejected[f"action.{exc.reason}"] += 1
            return False
        if action >= len(ACTIONS):
            self.rejected["action.bad_action"] += 1
            return False
        self._actions[(att.epoch, att.sequence_number)] = action
        while len(self._actions) > self._keep:
            del self._actions[next(iter(self._actions))]
        return True

    def pending(self) -> int:
        """Twists not taken yet."""
        return len(self._twists)

    def awaits_grip(self) -> bool:
        """The oldest Twist is a zero one whose action has not come (it may be a grip)."""
        if not self._twists:
            return False
        epoch, seq, motion, _ = self._twists[0]
        return motion is None and (epoch, seq) not in self._actions

    def take_next(self) -> BaseCommand | None:
        """The oldest Twist not taken (lock-step: one decision per tick), None if none."""
        if not self._twists:
            return None
        return self._resolve(*self._twists.popleft())

    def take_newest(self, since_s: float) -> BaseCommand | None:
        """The newest Twist that arrived at or after ``since_s`` (real time: the command that
        answered the tick); every older one is dropped. None if none."""
        newest = None
        while self._twists:
            item = self._twists.popleft()
            if item[3] >= since_s:
                newest = item
        return None if newest is None else self._resolve(*newest)

    def _resolve(self, epoch: int, seq: int, motion: int | None, arrival_s: float) -> BaseCommand:
        if motion is None and self._actions.get((epoch, seq)) == GRIP:
            motion = GRIP
        return BaseCommand(motion, arrival_s, epoch, seq)
