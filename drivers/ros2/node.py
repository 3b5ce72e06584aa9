"""A ROS 2 node on Zenoh, as far as publishing goes: one session, a publisher per topic in the cell's dialect.

With rmw_zenoh every sample gets its attachment (a sequence per publisher, the wall-clock time, the publisher's
GID) and every publisher its liveliness token beside the node's, so `ros2 node list` and `ros2 topic list`
show them; with zenoh-bridge-ros2dds the bytes go on the topic's name, as the bridge routes them.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from drivers.ros2.bridge import bridge_key
from drivers.ros2.rmw_zenoh import Attachment, AttachmentError, Node, gid_of, qos_chunk, topic_key

CONNECT_TIMEOUT_MS = 2000
"""How long a client waits for the ROS 2 graph's router before giving up [ms]."""


def graph_session(connect: Sequence[str]) -> Any:
    """A Zenoh client session to the ROS 2 graph's router(s) at `connect` (multicast and gossip scouting off).

    Raises:
        ConnectionError: no router answered within `CONNECT_TIMEOUT_MS`.
    """
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as err:
        msg = f"no Zenoh router of the ROS 2 graph answered at {', '.join(connect)}: {err}"
        raise ConnectionError(msg) from err


def has_attachment(sample: Any) -> bool:
    """Whether a Zenoh sample carries rmw_zenoh's attachment (its subscribers drop one that does not)."""
    att = sample.attachment
    try:
        Attachment.decode(None if att is None else att.to_bytes())
    except AttachmentError:
        return False
    return True


class Ros2Node:
    """A node named `name` in `namespace` of the graph whose Zenoh router is at `connect`."""

    def __init__(
        self,
        connect: str,
        name: str,
        *,
        dialect: str = "rmw_zenoh",
        domain: int = 0,
        namespace: str = "",
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        """Open the session and declare the node's token.

        Raises:
            ValueError: an unknown dialect.
            ConnectionError: no router answered at `connect` within 2 s.
        """
        if dialect not in ("rmw_zenoh", "bridge"):
            msg = f"ROS 2 dialect must be rmw_zenoh or bridge, got {dialect!r}"
            raise ValueError(msg)
        self.dialect, self.domain, self.wall_ns = dialect, domain, wall_ns
        self.session: Any = graph_session([connect])
        self.node = Node(domain, str(self.session.zid()), 0, name, namespace)
        self._lock = threading.Lock()
        self._publishers: dict[str, tuple[Any, bytes, list[int]]] = {}  # topic → (publisher, gid, [sequence])
        self._declared: list[Any] = []
        if dialect == "rmw_zenoh":
            self._declared.append(self.session.liveliness().declare_token(self.node.token()))

    def publish(self, topic: str, ros_type: str, data: bytes) -> None:
        """Publish CDR bytes of `ros_type` on `topic` (its publisher and token declared on first use)."""
        with self._lock:
            entry = self._publishers.get(topic)
            if entry is None:
                key = topic_key(self.domain, topic, ros_type) if self.dialect == "rmw_zenoh" else bridge_key(topic)
                gid = b""
                if self.dialect == "rmw_zenoh":
                    token = self.node.endpoint_token(True, len(self._publishers) + 1, topic, ros_type, qos_chunk(10))
                    gid = gid_of(token)
                    self._declared.append(self.session.liveliness().declare_token(token))
                entry = (self.session.declare_publisher(key), gid, [0])
                self._publishers[topic] = entry
            publisher, gid, sequence = entry
            sequence[0] += 1
            seq = sequence[0]
        if self.dialect == "rmw_zenoh":
            publisher.put(data, attachment=Attachment(seq, self.wall_ns(), gid).encode())
        else:
            publisher.put(data)

    def close(self) -> None:
        """Undeclare everything and close the session."""
        with self._lock:
            for publisher, _gid, _seq in self._publishers.values():
                publisher.undeclare()
            self._publishers.clear()
        for entity in reversed(self._declared):
            entity.undeclare()
        self._declared.clear()
        self.session.close()
