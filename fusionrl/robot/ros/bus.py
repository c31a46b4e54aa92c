"""The robot side on zenoh the way rmw_zenoh does it: a ROS 2 node's liveliness tokens, its
publishers (each sample with its attachment) and its subscriptions (fusionrl/robot/ros/names.py has
the formats and where they come from).

A :class:`RosNode` is one ROS 2 node inside one of our processes: it holds the node's ``NN``
token and one ``MP`` or ``MS`` token per publisher or subscription for as long as they live, so
``ros2 node list`` and ``ros2 topic list`` under rmw_zenoh see them. Delivery follows the robot
side's rule (fusionrl/robot/bus.py): in real time a publisher drops under congestion, as rmw_zenoh
does for a keep-last QoS, and a best-effort QoS (the lidars' sensor-data profile) is sent best
effort; in lock-step everything is BLOCK and reliable, whatever the QoS the token announces.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from fusionrl.robot.ros.names import (
    BEST_EFFORT,
    Attachment,
    MsgType,
    Qos,
    encode_attachment,
    entity_gid,
    entity_token,
    node_token,
    topic_key,
)

__all__ = ["RosNode", "RosPublisher"]


class RosPublisher:
    """One topic's zenoh publisher and token; :meth:`put` numbers and stamps every sample."""

    def __init__(self, pub: Any, token: Any, gid: bytes, key: str) -> None:
        self._pub = pub
        self._token = token
        self.gid = gid
        self.key = key
        self._lock = threading.Lock()
        self._seq = 0

    def put(self, payload: bytes, *, seq: int | None = None) -> int:
        """Publish CDR ``payload``; the attachment's sequence number is ``seq`` or the next one
        (from 1). Returns the number used."""
        with self._lock:
            self._seq = self._seq + 1 if seq is None else seq
            number = self._seq
        att = Attachment(number, time.time_ns(), self.gid)
        self._pub.put(payload, attachment=encode_attachment(att))
        return number

    @property
    def matching(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def close(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosNode:
    """A ROS 2 node (``name`` in ``namespace``) in ``session``, on ROS domain ``domain_id``."""

    def __init__(
        self,
        session: zenoh.Session,
        *,
        name: str,
        domain_id: int,
        epoch: int,
        namespace: str = "/",
        lockstep: bool = False,
    ) -> None:
        self._session = session
        self.name = name
        self.namespace = namespace
        self.domain_id = domain_id
        self.epoch = epoch
        self.lockstep = lockstep
        self.zid = str(session.zid())
        self._node_id = 0  # one node per session here, as rmw_zenoh numbers them from 0
        self._next_entity = 1
        self._closers: list[Callable[[], None]] = []
        token = session.liveliness().declare_token(
            node_token(domain_id, self.zid, self._node_id, name=name, namespace=namespace)
        )
        self._closers.append(token.undeclare)

    def _token(self, kind: str, topic: str, msgtype: MsgType, qos: Qos) -> tuple[str, Any]:
        eid = self._next_entity
        self._next_entity += 1
        key = entity_token(
            self.domain_id,
            self.zid,
            self._node_id,
            eid,
            kind=kind,
            node=self.name,
            topic=topic,
            msgtype=msgtype,
            qos=qos,
            namespace=self.namespace,
        )
        return key, self._session.liveliness().declare_token(key)

    def publisher(self, topic: str, msgtype: MsgType, qos: Qos) -> RosPublisher:
        token_key, token = self._token("MP", topic, msgtype, qos)
        key = topic_key(self.domain_id, topic, msgtype)
        if self.lockstep:
            pub = self._session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        else:
            reliability = (
                zenoh.Reliability.BEST_EFFORT
                if qos.reliability == BEST_EFFORT
                else zenoh.Reliability.RELIABLE
            )
            pub = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.DROP, reliability=reliability
            )
        return RosPublisher(pub, token, entity_gid(token_key, self.epoch), key)

    def subscribe(
        self,
        topics: list[str],
        msgtype: MsgType,
        qos: Qos,
        key: str,
        callback: Callable[[Any], None],
    ) -> None:
        """One zenoh subscriber on ``key`` (it may hold wildcards: any publisher of the type,
        whatever its hash) and one ``MS`` token per topic in ``topics``."""
        for topic in topics:
            _, token = self._token("MS", topic, msgtype, qos)
            self._closers.append(token.undeclare)
        sub = self._session.declare_subscriber(key, callback)
        self._closers.append(sub.undeclare)

    def close(self) -> None:
        """Undeclare the subscriptions and every token this node holds (publishers close
        themselves: :meth:`RosPublisher.close`)."""
        for close in reversed(self._closers):
            close()
        self._closers.clear()
