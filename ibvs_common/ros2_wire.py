"""ROS 2 on Zenoh as ``rmw_zenoh_cpp`` puts it on the wire: key expressions, liveliness tokens,
the sample attachment, and the CDR messages of a camera. Pure: strings and bytes, no session.

The rules (rmw_zenoh's ``docs/design.md``; the QoS field in ``liveliness_utils.cpp``):

* data key: ``<domain_id>/<topic without its leading slash>/<DDS type name>/<type hash>``, e.g.
  ``0/camera/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31d41...``;
* every sample carries a 33-byte attachment: the publisher's sequence number (int64 LE), the
  source timestamp (ns since the Unix epoch, int64 LE), the GID length (one byte, 16) and the
  16-byte GID. rmw_zenoh drops samples without it;
* every node, publisher and subscription holds a liveliness token, which is what ``ros2 node
  list`` / ``ros2 topic list`` read::

    @ros2_lv/<domain>/<session id>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>
    @ros2_lv/<domain>/<session id>/<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node name>/
        <topic>/<DDS type name>/<type hash>/<qos>

  with every ``/`` inside a name replaced by ``%`` (an empty enclave or namespace is ``%``);
* the GID of an entity is the XXH3-128 hash of its token, low 64 bits then high 64 bits, each
  little endian;
* the QoS field lists reliability, durability, history ``,`` depth, deadline, lifespan and
  liveliness, ``:``-separated, each left empty where it equals rmw_zenoh's default (reliable,
  volatile, keep last, depth 42, infinite durations, automatic liveliness).

Type hashes are REP-2016's RIHS01, computed from the message definitions (rosbags' Jazzy store).
Messages are CDR, little endian, with the 4-byte encapsulation header (rosbags serializes them).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache

import xxhash

__all__ = ["IMAGE", "COMPRESSED_IMAGE", "CAMERA_INFO", "Attachment", "QoS", "DEFAULT_QOS", "SENSOR_DATA_QOS",
           "type_hash", "dds_type_name", "topic_key", "mangle", "node_token", "endpoint_token", "entity_gid",
           "typestore", "image_type_of_topic", "camera_info_topic_of", "serialize", "deserialize"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

_ADMIN_SPACE = "@ros2_lv"
_ATTACHMENT = struct.Struct("<qqB16s")
_GID_LEN = 16


@lru_cache(maxsize=1)
def typestore():
    """rosbags' ROS 2 Jazzy type store: the message classes, CDR (de)serialization and RIHS01 hashes."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def serialize(msg, msgtype: str) -> bytes:
    """``msg`` (a rosbags message of ``msgtype``) as little-endian CDR with its encapsulation header."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(payload: bytes, msgtype: str):
    """A CDR payload as a rosbags message of ``msgtype``; ValueError (or rosbags' own) if malformed."""
    return typestore().deserialize_cdr(payload, msgtype)


@lru_cache(maxsize=None)
def type_hash(msgtype: str) -> str:
    """REP-2016 type hash of ``msgtype`` (``sensor_msgs/msg/Image``), ``RIHS01_<64 hex digits>``."""
    return typestore().hash_rihs01(msgtype)


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (the name DDS and rmw_zenoh use)."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def _check_topic(topic: str) -> str:
    name = topic.strip("/")
    if not name or "//" in name or any(c in name for c in "*$?#") or " " in name:
        raise ValueError(f"not a ROS 2 topic name: {topic!r}")
    return name


def topic_key(domain_id: int, topic: str, msgtype: str) -> str:
    """The Zenoh key expression of ``topic`` (its fully qualified name) in ``domain_id``."""
    return f"{int(domain_id)}/{_check_topic(topic)}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


def mangle(name: str) -> str:
    """A name inside a liveliness token: each ``/`` replaced by ``%``; empty -> ``%``."""
    return name.replace("/", "%") if name else "%"


@dataclass(frozen=True)
class QoS:
    """The QoS of a publisher or subscription as far as it reaches the wire (the graph tokens)."""

    reliability: str = "reliable"  # reliable | best_effort
    durability: str = "volatile"  # volatile | transient_local
    depth: int = 42

    def keyexpr(self) -> str:
        """rmw_zenoh's compact QoS field (``qos_to_keyexpr``): defaults left empty."""
        reliability = {"reliable": "", "best_effort": "2"}[self.reliability]
        durability = {"volatile": "", "transient_local": "1"}[self.durability]
        depth = "" if self.depth == 42 else str(self.depth)
        return f"{reliability}:{durability}:,{depth}:,:,:,,"


DEFAULT_QOS = QoS(depth=10)
"""rclcpp/rclpy's default for a publisher or subscription (reliable, volatile, keep last 10)."""
SENSOR_DATA_QOS = QoS("best_effort", "volatile", 5)
"""``rclcpp::SensorDataQoS``: what camera drivers publish with."""


def node_token(domain_id: int, session_id: str, node_id: int, namespace: str, node_name: str, enclave: str = "") -> str:
    """The liveliness token of a node (kind ``NN``)."""
    return "/".join([_ADMIN_SPACE, str(int(domain_id)), session_id, str(node_id), str(node_id), "NN",
                     mangle(enclave), mangle(namespace), mangle(node_name)])


def endpoint_token(kind: str, domain_id: int, session_id: str, node_id: int, entity_id: int, namespace: str,
                   node_name: str, topic: str, msgtype: str, qos: QoS, enclave: str = "") -> str:
    """The liveliness token of a publisher (``MP``) or subscription (``MS``) on ``topic``."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"endpoint kind must be MP or MS, got {kind!r}")
    fq_topic = "/" + _check_topic(topic)
    return "/".join([_ADMIN_SPACE, str(int(domain_id)), session_id, str(node_id), str(entity_id), kind,
                     mangle(enclave), mangle(namespace), mangle(node_name), mangle(fq_topic),
                     dds_type_name(msgtype), type_hash(msgtype), qos.keyexpr()])


def entity_gid(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh derives from an entity's liveliness token."""
    h = xxhash.xxh3_128_intdigest(token.encode())
    return (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample: sequence number, source time (ns since the Unix
    epoch) and the publisher's GID."""

    seq: int
    stamp_ns: int
    gid: bytes

    def to_bytes(self) -> bytes:
        if len(self.gid) != _GID_LEN:
            raise ValueError(f"a GID has {_GID_LEN} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.seq, self.stamp_ns, _GID_LEN, self.gid)

    @classmethod
    def from_bytes(cls, data: bytes) -> "Attachment":
        """Parse an attachment; ValueError with the reason if it is not rmw_zenoh's layout."""
        if len(data) != _ATTACHMENT.size:
            raise ValueError(f"an rmw_zenoh attachment has {_ATTACHMENT.size} bytes, got {len(data)}")
        seq, stamp_ns, gid_len, gid = _ATTACHMENT.unpack(data)
        if gid_len != _GID_LEN:
            raise ValueError(f"attachment GID length {gid_len}, expected {_GID_LEN}")
        return cls(seq, stamp_ns, gid)


def image_type_of_topic(topic: str) -> str:
    """The message type a camera topic carries: image_transport's ``.../compressed`` is a
    CompressedImage, anything else an Image."""
    return COMPRESSED_IMAGE if ("/" + _check_topic(topic)).endswith("/compressed") else IMAGE


def camera_info_topic_of(image_topic: str) -> str:
    """image_transport's convention: the CameraInfo of ``/ns/image_raw[/compressed]`` is ``/ns/camera_info``."""
    parts = _check_topic(image_topic).split("/")
    if parts[-1] == "compressed":
        parts = parts[:-1]
    return "/" + "/".join(parts[:-1] + ["camera_info"])
