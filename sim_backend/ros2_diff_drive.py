"""A simulated ROS 2 robot: a `diff_drive_controller` on Zenoh, for testing the `ros2` base without ROS.

Written from the behaviour of ros2_controllers' `diff_drive_controller` and from rmw_zenoh's design document,
not from `drivers/ros2`: the two implementations of the wire can then disagree when one of them is wrong (the
CDR bytes come from `rosbags`, the kept library, on both sides; the keys, the attachment and the tokens are
formatted here again).

What it does, per `diff_drive_controller` (Jazzy):
- takes `TwistStamped` (or `Twist`) on `<ns>/cmd_vel`; a command whose stamp is zero is taken as of now, one older
  than the command timeout is dropped; with no fresh command for `cmd_vel_timeout` (0.5 s) it brakes to zero;
- with rmw_zenoh, a sample without the 33-byte attachment is dropped, as rmw_zenoh's subscribers drop it;
- integrates its pose as a unicycle at `rate_hz` and publishes `nav_msgs/Odometry` on `<ns>/odom` (frame `odom`,
  child `base_link`) with an attachment, and declares the liveliness tokens of a node `diff_drive_controller`
  with its subscription and publisher.

Driven by a world instead (`on_twist` given, as the simulated cell's ROS 2 graph does): it hands every command
taken to `on_twist(v, ω)`, counts them for the world to wait on (`wait_for_drives`, as the Create 2 emulator's),
and the world calls `step(t_ns, v, ω)` once a period: the brake after `cmd_vel_timeout` then follows the sim
clock, and the odometry it publishes is the world's encoders', dead-reckoned and stamped with the sim clock.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

NS = 1_000_000_000
CMD_VEL_TIMEOUT_S = 0.5
"""`diff_drive_controller`'s default `cmd_vel_timeout` [s]."""


def jazzy_typestore() -> Any:
    """A fresh `rosbags` typestore of ROS 2 Jazzy."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@dataclass
class RobotCounts:
    """What the simulated robot took and refused.

    Attributes:
        commands: commands taken.
        no_attachment: samples dropped for a missing or malformed attachment.
        stale: commands dropped for a stamp older than the timeout.
        timeouts: brakes after no fresh command for the timeout.
        odometry: odometry messages published.
    """

    commands: int = 0
    no_attachment: int = 0
    stale: int = 0
    timeouts: int = 0
    odometry: int = 0


class SimDiffDrive:
    """One simulated robot on its own Zenoh session, stepped by a thread until `close()`."""

    def __init__(
        self,
        connect: str,
        namespace: str = "/",
        *,
        dialect: str = "rmw_zenoh",
        domain: int = 0,
        stamped: bool = True,
        rate_hz: float = 50.0,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        wall_ns: Callable[[], int] = time.time_ns,
        on_twist: Callable[[float, float], None] | None = None,
    ) -> None:
        """Connect to the router at `connect`; nothing moves before `start()` (or, with `on_twist`, `step()`)."""
        import zenoh

        self.ns = "/" + namespace.strip("/")
        self.dialect, self.domain, self.stamped, self.rate_hz = dialect, domain, stamped, rate_hz
        self.pose = list(pose)
        self.v = self.w = 0.0
        self.counts = RobotCounts()
        self.wall_ns = wall_ns
        self.on_twist = on_twist
        self.off = False
        self._lock = threading.Lock()
        self._taken = threading.Condition(self._lock)
        self._cmd_sim_ns: int | None = None  # world-driven: the sim time of the last fresh command
        self._sim_ns = 0
        self._cmd: tuple[float, float] = (0.0, 0.0)
        self._cmd_at: float | None = None  # monotonic time of the last fresh command
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ts = jazzy_typestore()
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/endpoints", json.dumps([connect]))
        self.session: Any = zenoh.open(cfg)
        self._connect = connect
        cmd_type = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
        self._cmd_type = cmd_type
        base = self.ns.rstrip("/")
        self.cmd_key = self._key(f"{base}/cmd_vel", cmd_type)
        self.odom_key = self._key(f"{base}/odom", "nav_msgs/msg/Odometry")
        self._sub: Any = self.session.declare_subscriber(self.cmd_key, self._on_cmd)
        self._pub: Any = self.session.declare_publisher(self.odom_key)
        self._seq = 0
        self._tokens: list[Any] = []
        if dialect == "rmw_zenoh":
            zid = str(self.session.zid())
            mangled_ns = self.ns.replace("/", "%") if self.ns != "/" else "%"
            node = f"@ros2_lv/{domain}/{zid}/0/{{eid}}/{{kind}}/%/{mangled_ns}/diff_drive_controller"
            self.tokens = [
                node.format(eid=0, kind="NN"),
                node.format(eid=1, kind="MS") + self._endpoint(f"{base}/cmd_vel", cmd_type),
                node.format(eid=2, kind="MP") + self._endpoint(f"{base}/odom", "nav_msgs/msg/Odometry"),
            ]
            self._tokens = [self.session.liveliness().declare_token(t) for t in self.tokens]
            self._gid = bytes(range(16))

    def _dds(self, ros_type: str) -> str:
        pkg, kind, name = ros_type.split("/")
        return f"{pkg}::{kind}::dds_::{name}_"

    def _key(self, topic: str, ros_type: str) -> str:
        name = topic.strip("/")
        if self.dialect == "bridge":
            return name
        return f"{self.domain}/{name}/{self._dds(ros_type)}/{self._ts.hash_rihs01(ros_type)}"

    def _endpoint(self, topic: str, ros_type: str) -> str:
        return f"/{topic.replace('/', '%')}/{self._dds(ros_type)}/{self._ts.hash_rihs01(ros_type)}/::,10:,:,:,,"

    def _on_cmd(self, sample: Any) -> None:
        if self.off:
            return
        if self.dialect == "rmw_zenoh":
            att = sample.attachment
            raw = None if att is None else att.to_bytes()
            if raw is None or len(raw) != 33 or raw[16] != 16:
                with self._lock:
                    self.counts.no_attachment += 1
                return
        try:
            msg = self._ts.deserialize_cdr(sample.payload.to_bytes(), self._cmd_type)
        except Exception:  # not a command: a real controller's middleware would not deliver it
            return
        twist = msg.twist if self.stamped else msg
        with self._lock:
            if self.stamped:
                stamp = int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)
                if stamp != 0 and self.wall_ns() - stamp > CMD_VEL_TIMEOUT_S * NS:
                    self.counts.stale += 1
                    return
            self._cmd = (float(twist.linear.x), float(twist.angular.z))
            self._cmd_at = time.monotonic()
            self._cmd_sim_ns = self._sim_ns
            cmd = self._cmd
        # Outside the lock (the world takes its own), and before the count: a world woken by the count has it.
        if self.on_twist is not None:
            self.on_twist(*cmd)
        with self._taken:
            self.counts.commands += 1
            self._taken.notify_all()

    @property
    def drives(self) -> int:
        """Commands taken so far."""
        return self.counts.commands

    def wait_for_drives(self, count: int, timeout_s: float) -> bool:
        """Wait until `count` commands were taken in all, each handed to `on_twist` (0 s: just look)."""
        with self._taken:
            return self._taken.wait_for(lambda: self.counts.commands >= count, timeout=timeout_s)

    def switch_off(self) -> None:
        """Answer nothing from now on: commands are ignored, no odometry is published."""
        self.off = True

    @property
    def port(self) -> str:
        """This robot's `ros2:` base URL."""
        return f"ros2:{self.ns}?connect={self._connect}&dialect={self.dialect}&domain={self.domain}" + (
            "" if self.stamped else "&cmd=twist"
        )

    def step(self, t_ns: int, v: float, w: float) -> None:
        """World-driven: the sim clock is at `t_ns` and the base moves at (v [m/s], ω [rad/s]) by its encoders;
        brake on a command older than the timeout (in sim time), dead-reckon and publish the odometry.

        Called without holding the world's lock: the brake hands zero to `on_twist`, which takes it."""
        with self._lock:
            dt = (t_ns - self._sim_ns) / NS
            self._sim_ns = t_ns
            brake = self._cmd_sim_ns is not None and t_ns - self._cmd_sim_ns > CMD_VEL_TIMEOUT_S * NS
            if brake:
                self._cmd, self._cmd_sim_ns = (0.0, 0.0), None
                self.counts.timeouts += 1
            self._advance(dt)
            self.v, self.w = v, w
        if brake and self.on_twist is not None:
            self.on_twist(0.0, 0.0)
        if not self.off:
            self._publish_odometry(t_ns)

    def start(self) -> None:
        """Start stepping and publishing."""
        self._thread = threading.Thread(target=self._run, name=f"sim-diff-drive {self.ns}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        due = time.monotonic()
        last = due
        while not self._stop.is_set():
            due += period
            self._stop.wait(max(0.0, due - time.monotonic()))
            now = time.monotonic()
            dt, last = now - last, now
            with self._lock:
                if self._cmd_at is not None and now - self._cmd_at > CMD_VEL_TIMEOUT_S:
                    self._cmd, self._cmd_at = (0.0, 0.0), None
                    self.counts.timeouts += 1
                self.v, self.w = self._cmd
                self._advance(dt)
            self._publish_odometry(self.wall_ns())

    def _advance(self, dt: float) -> None:
        """Move the pose `dt` seconds as a unicycle at (v, ω); caller holds the lock."""
        x, y, th = self.pose
        self.pose = [x + self.v * math.cos(th) * dt, y + self.v * math.sin(th) * dt, th + self.w * dt]

    def _publish_odometry(self, now: int) -> None:
        import numpy as np

        ts, types = self._ts, self._ts.types
        x, y, th = self.pose
        stamp = types["builtin_interfaces/msg/Time"](sec=now // NS, nanosec=now % NS)
        header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="odom")
        quat = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))
        point = types["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
        pose = types["geometry_msgs/msg/PoseWithCovariance"](
            pose=types["geometry_msgs/msg/Pose"](position=point, orientation=quat), covariance=np.zeros(36)
        )
        vec = types["geometry_msgs/msg/Vector3"]
        twist = types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=vec(x=self.v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=self.w)
            ),
            covariance=np.zeros(36),
        )
        msg = types["nav_msgs/msg/Odometry"](header=header, child_frame_id="base_link", pose=pose, twist=twist)
        data = bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
        if self.dialect == "rmw_zenoh":
            self._seq += 1
            self._pub.put(data, attachment=struct.pack("<qqB", self._seq, now, 16) + self._gid)
        else:
            self._pub.put(data)
        self.counts.odometry += 1

    def close(self) -> None:
        """Stop stepping, undeclare and close the session."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for token in self._tokens:
            token.undeclare()
        self._sub.undeclare()
        self._pub.undeclare()
        self.session.close()

    def __enter__(self) -> SimDiffDrive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
