"""A ROS 2 node on a Zenoh session, as rmw_zenoh_cpp shows one to the ROS graph.

The node and each of its publishers and subscriptions hold a liveliness token, so ``ros2 node
list`` and ``ros2 topic list -v`` (with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp``) show them. Every
published sample carries rmw_zenoh's attachment. The formats are in :mod:`ibvs_common.ros2_wire`.

Subscriptions match any type hash (``*``): a Humble publisher (``TypeHashNotSupported``) and a
Jazzy or newer one (``RIHS01_...``) both reach them.
"""

from __future__ import annotations

import itertools
import time
from typing import Callable

import zenoh

from ibvs_common import ros2_wire
from ibvs_common.ros2_wire import Attachment, QoS, SENSOR_DATA_QOS

__all__ = ["Ros2Node", "Ros2Publisher", "subscription_key"]


def subscription_key(domain_id: int, topic: str, msgtype: str) -> str:
    """The data key of ``topic`` with the type hash left open."""
    return ros2_wire.topic_key(domain_id, topic, msgtype).rsplit("/", 1)[0] + "/*"


class Ros2Publisher:
    """Puts CDR payloads on a topic's key with the attachment (sequence, wall-clock stamp, GID)."""

    def __init__(self, publisher, gid: bytes):
        self._publisher, self.gid = publisher, gid
        self._seq = itertools.count(1)

    @property
    def matching_status(self):
        """The Zenoh publisher's matching status (``.matching``: a subscriber is known)."""
        return self._publisher.matching_status

    def put(self, payload: bytes) -> None:
        attachment = Attachment(next(self._seq), time.time_ns(), self.gid).to_bytes()
        self._publisher.put(payload, attachment=attachment)


class Ros2Node:
    """Node ``name`` in ``namespace`` (``""`` is the root) on ROS domain ``domain_id``."""

    def __init__(self, session: zenoh.Session, name: str, namespace: str = "", domain_id: int = 0):
        self.session, self.name, self.namespace, self.domain_id = session, name, namespace, domain_id
        self.session_id = str(session.info.zid())
        self._node_id = 0
        self._entity_ids = itertools.count(1)
        self._tokens = [session.liveliness().declare_token(
            ros2_wire.node_token(domain_id, self.session_id, self._node_id, namespace, name))]

    def _token(self, kind: str, topic: str, msgtype: str, qos: QoS) -> str:
        token = ros2_wire.endpoint_token(kind, self.domain_id, self.session_id, self._node_id, next(self._entity_ids),
                                         self.namespace, self.name, topic, msgtype, qos)
        self._tokens.append(self.session.liveliness().declare_token(token))
        return token

    def publisher(self, topic: str, msgtype: str, qos: QoS = SENSOR_DATA_QOS,
                  congestion_control=zenoh.CongestionControl.DROP) -> Ros2Publisher:
        token = self._token("MP", topic, msgtype, qos)
        reliability = zenoh.Reliability.BEST_EFFORT if qos.reliability == "best_effort" else zenoh.Reliability.RELIABLE
        publisher = self.session.declare_publisher(ros2_wire.topic_key(self.domain_id, topic, msgtype),
                                                   congestion_control=congestion_control, reliability=reliability)
        return Ros2Publisher(publisher, ros2_wire.entity_gid(token))

    def subscribe(self, topic: str, msgtype: str, callback: Callable, qos: QoS = SENSOR_DATA_QOS):
        """``callback(sample)`` for each sample on ``topic`` (any type hash)."""
        self._token("MS", topic, msgtype, qos)
        return self.session.declare_subscriber(subscription_key(self.domain_id, topic, msgtype), callback)

    def close(self) -> None:
        for token in self._tokens:
            token.undeclare()
        self._tokens.clear()
