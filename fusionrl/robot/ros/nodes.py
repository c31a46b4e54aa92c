"""The ROS 2 ends of the sensor node and the policy node (``--wire ros2``): what each puts on
zenoh and hears, in rmw_zenoh's format (fusionrl/robot/ros/topics.py lists the topics)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from fusionrl.robot.config import RobotConfig
from fusionrl.robot.ros.bus import RosNode
from fusionrl.robot.ros.cdr import TwistMsg, encode_laserscan, encode_twist, encode_uint8
from fusionrl.robot.ros.commands import CommandBook
from fusionrl.robot.ros.names import (
    CMD_VEL_QOS,
    LASER_SCAN,
    SENSOR_DATA_QOS,
    TWIST,
    UINT8,
    topic_key,
)
from fusionrl.robot.ros.scans import FRAME_IDS, to_laserscan
from fusionrl.robot.ros.topics import (
    ACTION_TOPIC,
    ACTION_TWISTS,
    CMD_VEL_TOPIC,
    SCAN_TOPICS,
    scan_subscription_key,
)
from fusionrl.robot.scan import Scan

__all__ = ["RosBase", "RosCommands", "RosScanOut"]


class RosScanOut:
    """A sensor node's ``/<sensor>/scan``: node ``<sensor>_lidar``, sensor-data QoS. Its
    sequence numbers start at 1, as ROS 2's do."""

    first_seq = 1

    def __init__(
        self, session: zenoh.Session, config: RobotConfig, *, sensor: str, epoch: int
    ) -> None:
        self._node = RosNode(
            session,
            name=f"{sensor}_lidar",
            domain_id=config.ros_domain_id,
            epoch=epoch,
            lockstep=config.lockstep,
        )
        self._pub = self._node.publisher(SCAN_TOPICS[sensor], LASER_SCAN, SENSOR_DATA_QOS)
        self._frame_id = FRAME_IDS[sensor]
        self._scan_time_s = config.tick_s

    @property
    def key(self) -> str:
        return self._pub.key

    def encode(self, scan: Scan) -> bytes:
        msg = to_laserscan(
            scan.ranges,
            capture_time_s=scan.capture_time_s,
            frame_id=self._frame_id,
            scan_time_s=self._scan_time_s,
        )
        return encode_laserscan(msg)

    def put(self, seq: int, payload: bytes) -> None:
        self._pub.put(payload, seq=seq)

    def close(self) -> None:
        self._pub.close()
        self._node.close()


class RosCommands:
    """The policy node's ROS side: hears every ``/<sensor>/scan``, says ``/cmd_vel`` and
    ``/robot/action`` each tick, a zero Twist on :meth:`close`."""

    def __init__(
        self,
        session: zenoh.Session,
        config: RobotConfig,
        *,
        epoch: int,
        on_scan: Callable[[Any], None],
    ) -> None:
        self._node = RosNode(
            session,
            name="policy",
            domain_id=config.ros_domain_id,
            epoch=epoch,
            lockstep=config.lockstep,
        )
        self._cmd = self._node.publisher(CMD_VEL_TOPIC, TWIST, CMD_VEL_QOS)
        self._action = self._node.publisher(ACTION_TOPIC, UINT8, CMD_VEL_QOS)
        self._node.subscribe(
            list(SCAN_TOPICS.values()),
            LASER_SCAN,
            SENSOR_DATA_QOS,
            scan_subscription_key(config.ros_domain_id),
            on_scan,
        )

    def command(self, action: int) -> None:
        self._cmd.put(encode_twist(ACTION_TWISTS[action]))
        self._action.put(encode_uint8(action))

    def close(self) -> None:
        try:
            self._cmd.put(encode_twist(TwistMsg()))  # a base with a last command keeps it
        finally:
            self._node.close()
            self._cmd.close()
            self._action.close()


class RosBase:
    """The plant's ROS side with ``plant_input = "cmd_vel"``: node ``base`` hears ``/cmd_vel``
    and ``/robot/action`` (any type hash) into a :class:`fusionrl.robot.ros.commands.CommandBook`,
    under ``cond``, whose waiters it wakes on every sample."""

    def __init__(
        self,
        session: zenoh.Session,
        config: RobotConfig,
        *,
        epoch: int,
        cond: Any,
        clock: Callable[[], float],
    ) -> None:
        self.book = CommandBook()
        self.cond = cond
        self._clock = clock
        self._node = RosNode(
            session,
            name="base",
            domain_id=config.ros_domain_id,
            epoch=epoch,
            lockstep=config.lockstep,
        )
        domain = config.ros_domain_id
        self._node.subscribe(
            [CMD_VEL_TOPIC],
            TWIST,
            CMD_VEL_QOS,
            topic_key(domain, CMD_VEL_TOPIC, TWIST, type_hash="*"),
            self._on_twist,
        )
        self._node.subscribe(
            [ACTION_TOPIC],
            UINT8,
            CMD_VEL_QOS,
            topic_key(domain, ACTION_TOPIC, UINT8, type_hash="*"),
            self._on_action,
        )

    @staticmethod
    def _attachment(sample: Any) -> bytes | None:
        att = sample.attachment
        return None if att is None else att.to_bytes()

    def _on_twist(self, sample: Any) -> None:
        arrival = self._clock()
        payload, att = sample.payload.to_bytes(), self._attachment(sample)
        with self.cond:
            self.book.on_twist(payload, att, arrival_s=arrival)
            self.cond.notify_all()

    def _on_action(self, sample: Any) -> None:
        payload, att = sample.payload.to_bytes(), self._attachment(sample)
        with self.cond:
            self.book.on_action(payload, att)
            self.cond.notify_all()

    def close(self) -> None:
        self._node.close()
