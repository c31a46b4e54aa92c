"""The base's view of the policy's ROS 2 commands (fusionrl/robot/ros/commands.py), pure: each Twist
back to the arena's motion, a zero Twist with /robot/action 6 a grip, every refusal by reason."""

from __future__ import annotations

import dataclasses

import pytest

from fusionrl.core.config import ConfigError
from fusionrl.core.spec import ACTIONS
from fusionrl.robot.config import build_config
from fusionrl.robot.ros.cdr import TwistMsg, encode_twist, encode_uint8
from fusionrl.robot.ros.commands import GRIP, CommandBook, motion_of_twist
from fusionrl.robot.ros.names import Attachment, encode_attachment
from fusionrl.robot.ros.topics import ACTION_TWISTS


def _att(seq: int, epoch: int = 5) -> bytes:
    return encode_attachment(Attachment(seq, 1_000 + seq, epoch.to_bytes(8, "little") + bytes(8)))


def test_every_motion_comes_back_from_its_twist_and_a_zero_twist_is_no_motion() -> None:
    assert GRIP == ACTIONS.index("grip") == 6
    for action, twist in enumerate(ACTION_TWISTS[:GRIP]):
        assert motion_of_twist(twist) == action
    assert motion_of_twist(ACTION_TWISTS[GRIP]) is None
    assert motion_of_twist(TwistMsg()) is None
    # a foreign controller's rounding is the same motion; another velocity is none
    nudged = dataclasses.replace(ACTION_TWISTS[0], linear_x=ACTION_TWISTS[0].linear_x + 1e-9)
    assert motion_of_twist(nudged) == 0
    for odd in (TwistMsg(linear_x=0.3), TwistMsg(linear_x=0.6, angular_z=0.1)):
        with pytest.raises(ValueError, match="no arena motion"):
            motion_of_twist(odd)


def test_lockstep_takes_one_decision_per_tick_in_order_and_grips_on_action_six() -> None:
    book = CommandBook()
    sent = [0, 5, GRIP, 3]
    for seq, action in enumerate(sent, start=1):
        assert book.on_twist(encode_twist(ACTION_TWISTS[action]), _att(seq), arrival_s=seq)
        assert book.on_action(encode_uint8(action), _att(seq))
    got = [book.take_next() for _ in sent]
    assert [c.action for c in got if c is not None] == sent
    assert [c.seq for c in got if c is not None] == [1, 2, 3, 4]
    assert book.take_next() is None


def test_a_zero_twist_waits_for_its_action_and_without_a_grip_the_base_stands() -> None:
    book = CommandBook()
    book.on_twist(encode_twist(TwistMsg()), _att(1), arrival_s=0.0)
    assert book.awaits_grip()
    book.on_action(encode_uint8(GRIP), _att(1, epoch=9))  # another publisher's: not this one
    assert book.awaits_grip()
    book.on_action(encode_uint8(GRIP), _att(1))
    assert not book.awaits_grip()
    assert book.take_next().action == GRIP  # type: ignore[union-attr]
    # the zero Twist a stopping node sends, with no action: stand still
    book.on_twist(encode_twist(TwistMsg()), _att(2), arrival_s=1.0)
    assert book.take_next().action is None  # type: ignore[union-attr]


def test_real_time_takes_the_newest_command_of_the_tick() -> None:
    book = CommandBook()
    for seq, (action, t) in enumerate([(0, 0.01), (1, 0.11), (2, 0.12)], start=1):
        book.on_twist(encode_twist(ACTION_TWISTS[action]), _att(seq), arrival_s=t)
    got = book.take_newest(0.1)
    assert got is not None and got.action == 2 and got.arrival_s == 0.12
    assert book.pending() == 0 and book.take_newest(0.0) is None
    book.on_twist(encode_twist(ACTION_TWISTS[3]), _att(4), arrival_s=0.05)
    assert book.take_newest(0.1) is None  # older than the tick: not its answer


def test_malformed_commands_are_counted_by_reason_and_never_taken() -> None:
    book = CommandBook()
    twist = encode_twist(ACTION_TWISTS[0])
    assert not book.on_twist(twist, None, arrival_s=0.0)
    assert not book.on_twist(twist, b"\x01\x02", arrival_s=0.0)
    assert not book.on_twist(twist[:-3], _att(1), arrival_s=0.0)
    assert not book.on_twist(encode_twist(TwistMsg(linear_x=0.25)), _att(2), arrival_s=0.0)
    assert not book.on_action(encode_uint8(7), _att(3))
    assert not book.on_action(encode_uint8(1), None)
    assert book.pending() == 0 and book.take_next() is None
    assert dict(book.rejected) == {
        "cmd_vel.no_attachment": 1,
        "cmd_vel.bad_attachment": 1,
        "cmd_vel.truncated": 1,
        "cmd_vel.bad_twist": 1,
        "action.bad_action": 1,
        "action.no_attachment": 1,
    }


def test_plant_input_cmd_vel_needs_the_ros_wire_and_names_the_field() -> None:
    assert build_config({}).plant_input == "action"
    assert build_config({"wire": "ros2", "plant_input": "cmd_vel"}).plant_input == "cmd_vel"
    with pytest.raises(ConfigError, match=r"robot\.plant_input: 'cmd_vel' needs wire 'ros2'"):
        build_config({"plant_input": "cmd_vel"})
    with pytest.raises(ConfigError, match=r"robot\.plant_input: Input should be"):
        build_config({"wire": "ros2", "plant_input": "twist"})
