"""A simulated ROS 2 motion-capture driver: bodies' poses on a ROS 2 graph over Zenoh, as labs' drivers publish.

`vrpn_mocap` publishes one `geometry_msgs/msg/PoseStamped` per body (`/vrpn_mocap/<body>/pose`), the
`motion_capture_tracking` node a `NamedPoseArray` on `/poses`, and either may broadcast `/tf`. This publisher does
each, at `rate_hz`, stamped with the wall clock (ROS time), with rmw_zenoh's attachment or on the DDS bridge's
keys; or, driven by a world (`publish`), what it is given, stamped with its capture time on the sim clock. Like
`sim_backend.ros2_diff_drive` it formats keys and attachments itself, not through `drivers/ros2`.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from sim_backend.ros2_diff_drive import NS, jazzy_typestore

NAMED_POSE_ARRAY = "motion_capture_tracking_interfaces/msg/NamedPoseArray"
Poses = Callable[[], dict[str, tuple[float, float, float]]]
"""Body name → (x [m], y [m], yaw [rad]) now."""


class SimMocap:
    """Publishes `poses()` as the chosen ROS 2 source until `close()`."""

    def __init__(
        self,
        connect: str,
        poses: Poses | None = None,
        *,
        source: str = "pose",
        dialect: str = "rmw_zenoh",
        domain: int = 0,
        rate_hz: float = 100.0,
        attachment: bool = True,
    ) -> None:
        """Connect to the graph's router at `connect` (`attachment=False`: a publisher that forgets it); `poses`
        is what `publish_once` and `start` publish (None: only `publish` is called)."""
        import zenoh
        from rosbags.typesys import get_types_from_msg

        self.poses, self.source, self.dialect, self.domain = poses, source, dialect, domain
        self.rate_hz, self.attachment = rate_hz, attachment
        self.ts = jazzy_typestore()
        if NAMED_POSE_ARRAY not in self.ts.types:
            types: dict[str, Any] = {}
            types.update(
                get_types_from_msg(
                    "string name\ngeometry_msgs/Pose pose\n", "motion_capture_tracking_interfaces/msg/NamedPose"
                )
            )
            types.update(get_types_from_msg("std_msgs/Header header\nNamedPose[] poses\n", NAMED_POSE_ARRAY))
            self.ts.register(types)
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/endpoints", json.dumps([connect]))
        self.session: Any = zenoh.open(cfg)
        self.published = 0
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def key(self, topic: str, ros_type: str) -> str:
        """The key a ROS 2 node publishes `topic` on, in this publisher's dialect."""
        name = topic.strip("/")
        if self.dialect == "bridge":
            return name
        pkg, kind, short = ros_type.split("/")
        return f"{self.domain}/{name}/{pkg}::{kind}::dds_::{short}_/{self.ts.hash_rihs01(ros_type)}"

    def _put(self, key: str, data: bytes, now: int) -> None:
        if self.dialect == "rmw_zenoh" and self.attachment:
            self._seq += 1
            self.session.put(key, data, attachment=struct.pack("<qqB", self._seq, now, 16) + bytes(16))
        else:
            self.session.put(key, data)
        self.published += 1

    def _pose(self, x: float, y: float, yaw: float) -> Any:
        t = self.ts.types
        quat = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=quat)

    def publish_once(self) -> None:
        """Publish every body's pose now, stamped with the wall clock (ROS time)."""
        assert self.poses is not None, "a SimMocap without poses() publishes only what publish() is given"
        self.publish(time.time_ns(), self.poses())

    def publish(self, now: int, poses: dict[str, tuple[float, float, float]]) -> None:
        """Publish `poses` (body name → x [m], y [m], yaw [rad]) captured at `now` [ns] (the stamp)."""
        t = self.ts.types
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=now // NS, nanosec=now % NS), frame_id="world"
        )
        if self.source == "pose":
            for name, (x, y, yaw) in poses.items():
                msg = t["geometry_msgs/msg/PoseStamped"](header=header, pose=self._pose(x, y, yaw))
                topic = f"/vrpn_mocap/{name}/pose"
                self._put(
                    self.key(topic, "geometry_msgs/msg/PoseStamped"),
                    bytes(self.ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped")),
                    now,
                )
        elif self.source == "named":
            named = [
                t["motion_capture_tracking_interfaces/msg/NamedPose"](name=n, pose=self._pose(*p))
                for n, p in poses.items()
            ]
            msg = t[NAMED_POSE_ARRAY](header=header, poses=named)
            self._put(self.key("/poses", NAMED_POSE_ARRAY), bytes(self.ts.serialize_cdr(msg, NAMED_POSE_ARRAY)), now)
        else:
            out = []
            for name, (x, y, yaw) in poses.items():
                p = self._pose(x, y, yaw)
                tr = t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0), rotation=p.orientation
                )
                out.append(t["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id=name, transform=tr))
            msg = t["tf2_msgs/msg/TFMessage"](transforms=out)
            self._put(
                self.key("/tf", "tf2_msgs/msg/TFMessage"),
                bytes(self.ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")),
                now,
            )

    def start(self) -> None:
        """Publish at `rate_hz` in a thread."""

        def run() -> None:
            period = 1.0 / self.rate_hz
            due = time.monotonic()
            while not self._stop.is_set():
                self.publish_once()
                due += period
                self._stop.wait(max(0.0, due - time.monotonic()))

        self._thread = threading.Thread(target=run, name="sim-mocap", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop publishing and close the session."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.session.close()

    def __enter__(self) -> SimMocap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
