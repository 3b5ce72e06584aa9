"""zenoh-bridge-ros2dds's wire: a DDS robot's topics as the bridge routes them on Zenoh.

The bridge maps a ROS 2 topic to the Zenoh key of its name without the leading slash (`/r1/cmd_vel` →
`r1/cmd_vel`), under the bridge's `namespace` when it has one, and carries the samples' CDR bytes as they are,
with no attachment; it announces its own endpoints to the ROS 2 graph, so Tandem declares no token there.
"""

from __future__ import annotations


def bridge_key(topic: str, namespace: str = "") -> str:
    """The key zenoh-bridge-ros2dds routes `topic` on (`namespace`: the bridge's own, "" for none)."""
    name = topic.strip("/")
    if not name:
        msg = f"topic {topic!r} has no name"
        raise ValueError(msg)
    prefix = namespace.strip("/")
    return f"{prefix}/{name}" if prefix else name
