"""rmw_zenoh's wire: what a ROS 2 node using `rmw_zenoh_cpp` puts on Zenoh, and expects from others.

From rmw_zenoh's design document (docs/design.md, "Topic and Service name mapping", "Publishers", "Graph
cache"):

- a topic's data key is `<domain>/<topic without its leading slash>/<DDS type name>/<type hash>`, e.g.
  `0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c…`; the hash is REP-2011's (RIHS01) of the type;
- every sample carries an attachment, which rmw_zenoh's subscribers require (a sample without one is dropped):
  the publisher's sequence number (int64), the source timestamp (int64 ns since the Unix epoch), both
  little-endian, then the publisher's GID as a one-byte length (16) and 16 bytes: 33 bytes;
- every node and endpoint declares a liveliness token under `@ros2_lv/<domain>/…`, which is how `ros2 node
  list` and `ros2 topic list` learn of them; names in a token are "mangled" (`/` → `%`, empty → `%`).
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from enum import StrEnum

from drivers.ros2.messages import dds_type_name, type_hash

ATTACHMENT_BYTES = 33
"""8 (sequence) + 8 (timestamp) + 1 (GID length) + 16 (GID)."""
GID_BYTES = 16
_ATTACHMENT = struct.Struct("<qqB16s")
LIVELINESS_ROOT = "@ros2_lv"


class AttachmentError(ValueError):
    """An attachment that is not rmw_zenoh's 33 bytes."""


@dataclass(frozen=True)
class Attachment:
    """The metadata rmw_zenoh sends with every sample.

    Attributes:
        sequence: the publisher's sample counter (from 1).
        source_ns: when it was published [ns since the Unix epoch].
        gid: the publisher's 16-byte global id.
    """

    sequence: int
    source_ns: int
    gid: bytes

    def encode(self) -> bytes:
        """The 33 bytes."""
        if len(self.gid) != GID_BYTES:
            msg = f"a GID is {GID_BYTES} bytes, got {len(self.gid)}"
            raise AttachmentError(msg)
        return _ATTACHMENT.pack(self.sequence, self.source_ns, GID_BYTES, self.gid)

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        """Parse an attachment.

        Raises:
            AttachmentError: missing, of another length, or a GID length other than 16.
        """
        if data is None:
            raise AttachmentError("no attachment (rmw_zenoh's subscribers drop such a sample)")
        if len(data) != ATTACHMENT_BYTES:
            msg = f"an attachment is {ATTACHMENT_BYTES} bytes, got {len(data)}"
            raise AttachmentError(msg)
        sequence, source_ns, gid_len, gid = _ATTACHMENT.unpack(data)
        if gid_len != GID_BYTES:
            msg = f"the attachment's GID length byte is {gid_len}, not {GID_BYTES}"
            raise AttachmentError(msg)
        return cls(sequence, source_ns, gid)


def topic_key(domain: int, topic: str, ros_type: str) -> str:
    """The data key of `topic` (e.g. `/r1/cmd_vel`) of `ros_type` on `domain`."""
    name = topic.strip("/")
    if not name:
        msg = f"topic {topic!r} has no name"
        raise ValueError(msg)
    return f"{domain}/{name}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


def mangle(name: str) -> str:
    """A name as a liveliness token's chunk: `/` → `%`, the empty or root name → `%`."""
    return name.replace("/", "%") if name.strip("/") else "%"


class Reliability(StrEnum):
    """A QoS reliability, as rmw's enum value in the QoS chunk ("" is the default, reliable)."""

    RELIABLE = ""
    BEST_EFFORT = "2"


def qos_chunk(depth: int, reliability: Reliability = Reliability.RELIABLE) -> str:
    """The compact QoS of a token: `<reliability>:<durability>:<history>,<depth>:<deadline>:<lifespan>:
    <liveliness>,<lease>`, each part empty where it is rmw_zenoh's default (volatile, keep-last, infinite
    deadline, lifespan and lease, automatic liveliness): depth 7 reliable is `::,7:,:,:,,`."""
    return f"{reliability.value}::,{depth}:,:,:,,"


@dataclass(frozen=True)
class Node:
    """A ROS 2 node as rmw_zenoh announces it.

    Attributes:
        domain: the ROS domain id.
        zid: the Zenoh session's id (lowercase hex).
        node_id: the node's entity id within its session.
        name: the node's name.
        namespace: its namespace ("" or "/": the root).
        enclave: its security enclave ("" for none).
    """

    domain: int
    zid: str
    node_id: int
    name: str
    namespace: str = ""
    enclave: str = ""

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (
            f"{LIVELINESS_ROOT}/{self.domain}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}"
        )

    def token(self) -> str:
        """The node's own liveliness token (`NN`; its entity id is its node id)."""
        return self._prefix(self.node_id, "NN")

    def endpoint_token(self, publisher: bool, entity_id: int, topic: str, ros_type: str, qos: str) -> str:
        """A publisher's (`MP`) or subscription's (`MS`) token on `topic`."""
        kind = "MP" if publisher else "MS"
        qualified = topic if topic.startswith("/") else f"/{topic}"
        return (
            f"{self._prefix(entity_id, kind)}/{mangle(qualified)}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos}"
        )


def gid_of(token: str) -> bytes:
    """A publisher's 16-byte GID, derived from its liveliness token (unique per endpoint, the same every time)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_BYTES).digest()
