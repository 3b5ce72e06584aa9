"""Poses from a ROS 2 motion-capture graph as Tandem's tracker frames (`tandem tracker --system ros2`).

Three sources, as labs run them:
- `pose`: one `geometry_msgs/msg/PoseStamped` topic per body (vrpn_mocap: `/vrpn_mocap/<body>/pose`); a body of
  `--bodies` names its topic;
- `named`: motion_capture_tracking's `NamedPoseArray` on one topic (default `/poses`); a body names its rigid body;
- `tf`: the transforms of `/tf`; a body names its child frame, whose parent must be the world frame.

The newest pose of each body since the last frame goes into a frame every 1/rate s, stamped on arrival with this
bridge's monotonic clock (the cell clock of a hardware run, as the motioncapture bridge's); a body with no new
pose since the last frame is left out of it (and reported once, then again when it returns), never replaced by
its last pose. The messages' own stamps (the mocap driver's, in ROS time) give the frame's `latency_ns`: now on
the wall clock less the oldest stamp in the frame, when it is a plausible 0–1 s (the host clocks agree). With
rmw_zenoh a sample without its attachment is refused, as rmw_zenoh's subscribers refuse it.

With `clock="stamp"` the messages' stamps are the cell clock instead: a frame is made for each capture stamp, as
soon as every body of that stamp came, or each missing one came with a newer stamp (a body's poses arrive in
order, but the bodies' topics are delivered independently of each other), or `STAMP_GRACE_S` after a newer
capture began (a body the cameras lost), stamped with it. That takes the
bridge's arrival jitter out of the frame times, and is how a cell whose mocap host keeps the time (a simulated
cell's sim clock, a mocap system stamping its captures) runs: every process follows the frames' stamps. The
frame number is then the stamp in periods of `rate_hz` (never less than one more than the last), so a lost
capture shows as a gap in the numbers, as from a tracker that counts its captures.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from drivers.mocap import BodyPresence
from drivers.ros2.bridge import bridge_key
from drivers.ros2.messages import (
    NAMED_POSE_ARRAY,
    POSE_STAMPED,
    TF_MESSAGE,
    MessageFormatError,
    decode_named_poses,
    decode_pose_stamped,
    decode_tf,
)
from drivers.ros2.node import graph_session, has_attachment
from drivers.ros2.rmw_zenoh import Node, qos_chunk, topic_key
from messages.control import Event
from messages.tracker import BodyPose, TrackerFrame

NS = 1_000_000_000
SOURCES = ("pose", "named", "tf")
CLOCKS = ("arrival", "stamp")
LATENCY_PLAUSIBLE_NS = NS
STAMP_WAIT_S = 0.1
"""With `clock="stamp"`, `next_frame` returns no frame after waiting this long for one [s of wall]."""
STAMP_GRACE_S = 0.05
"""With `clock="stamp"`, a capture some body is missing from goes out this long after a newer one began [s]."""


class Ros2PoseSource:
    """Frames from a ROS 2 graph, with `drivers.mocap.MocapSource`'s interface (`next_frame`, `seq`, `missing`)."""

    def __init__(
        self,
        connect: str,
        bodies: Mapping[str, str],
        *,
        source: str = "pose",
        dialect: str = "rmw_zenoh",
        domain: int = 0,
        topic: str = "/poses",
        world: str = "world",
        rate_hz: float = 100.0,
        clock: str = "arrival",
        clock_ns: Callable[[], int] = time.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        """Connect to the graph's router at `connect` and subscribe.

        Raises:
            ValueError: an unknown source or dialect, a rate that is not positive.
            ConnectionError: no router answered at `connect`.
        """
        if source not in SOURCES:
            msg = f"ROS 2 tracker source must be one of {', '.join(SOURCES)}, got {source!r}"
            raise ValueError(msg)
        if dialect not in ("rmw_zenoh", "bridge"):
            msg = f"ROS 2 dialect must be rmw_zenoh or bridge, got {dialect!r}"
            raise ValueError(msg)
        if clock not in CLOCKS:
            msg = f"ROS 2 tracker clock must be one of {', '.join(CLOCKS)}, got {clock!r}"
            raise ValueError(msg)
        if not rate_hz > 0.0:
            msg = f"rate must be > 0 Hz, got {rate_hz}"
            raise ValueError(msg)
        self.bodies = dict(bodies)
        self.source, self.dialect, self.domain, self.world = source, dialect, domain, world
        self.period_ns = round(NS / rate_hz)
        self.clock_ns, self.wall_ns = clock_ns, wall_ns
        self.seq = 0
        self._presence = BodyPresence(self.bodies)
        self.missing = self._presence.missing
        self.refused = 0
        self._lock = threading.Lock()
        self._came = threading.Condition(self._lock)
        self._newest: dict[str, tuple[int, tuple[float, float, float]]] = {}  # body → (stamp ns, pose)
        self.clock = clock
        self._by_stamp: dict[int, dict[str, tuple[float, float, float]]] = {}  # clock="stamp": captures to go out
        self._newest_stamp: dict[str, int] = {}  # clock="stamp": each body's newest stamp
        self._superseded: dict[int, float] = {}  # clock="stamp": when (monotonic s) a newer capture than it began
        self._last_stamp = -1
        self._next_ns: int | None = None
        self.session: Any = graph_session([connect])
        self._declared: list[Any] = []
        by_topic: dict[str, tuple[str, Callable[[bytes], None]]] = {}
        if source == "pose":
            for cell, name in self.bodies.items():
                by_topic[name] = (POSE_STAMPED, functools.partial(self._on_pose, cell))
        elif source == "named":
            by_topic[topic] = (NAMED_POSE_ARRAY, self._on_named)
        else:
            by_topic["/tf"] = (TF_MESSAGE, self._on_tf)
        node = Node(domain, str(self.session.zid()), 0, "tandem_tracker")
        tokens = [node.token()]
        for k, (name, (ros_type, handler)) in enumerate(by_topic.items(), 1):
            key = topic_key(domain, name, ros_type) if dialect == "rmw_zenoh" else bridge_key(name)
            self._declared.append(self.session.declare_subscriber(key, self._receiver(handler)))
            tokens.append(node.endpoint_token(False, k, name, ros_type, qos_chunk(10)))
        if dialect == "rmw_zenoh":
            self._declared += [self.session.liveliness().declare_token(t) for t in tokens]

    def _receiver(self, handler: Callable[[bytes], None]) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            if self.dialect == "rmw_zenoh" and not has_attachment(sample):
                with self._lock:
                    self.refused += 1
                return
            try:
                handler(sample.payload.to_bytes())
            except MessageFormatError:
                with self._lock:
                    self.refused += 1

        return on_sample

    def _keep(self, cell: str, stamp_ns: int, pose: tuple[float, float, float]) -> None:
        with self._came:
            if self.clock == "arrival":
                self._newest[cell] = (stamp_ns, pose)
            elif stamp_ns > self._last_stamp:
                if stamp_ns not in self._by_stamp:
                    now = time.monotonic()
                    for older in self._by_stamp:
                        self._superseded.setdefault(older, now)
                self._by_stamp.setdefault(stamp_ns, {})[cell] = pose
                self._newest_stamp[cell] = max(stamp_ns, self._newest_stamp.get(cell, -1))
                self._came.notify_all()

    def _on_pose(self, cell: str, data: bytes) -> None:
        p = decode_pose_stamped(data)
        self._keep(cell, p.t_ns, (p.x_m, p.y_m, p.yaw_rad))

    def _on_named(self, data: bytes) -> None:
        stamp, _frame, poses = decode_named_poses(data)
        for cell, name in self.bodies.items():
            if name in poses:
                self._keep(cell, stamp, poses[name])

    def _on_tf(self, data: bytes) -> None:
        by_child = {name: cell for cell, name in self.bodies.items()}
        for tr in decode_tf(data):
            cell = by_child.get(tr.child)
            if cell is not None and tr.parent == self.world:
                self._keep(cell, tr.pose.t_ns, (tr.pose.x_m, tr.pose.y_m, tr.pose.yaw_rad))

    def next_frame(self) -> tuple[TrackerFrame | None, list[Event]]:
        """Wait for the next period; the bodies that came since the last frame, and who went missing or came back.

        With `clock="stamp"`: the next capture's frame, or None after `STAMP_WAIT_S` without one."""
        if self.clock == "stamp":
            return self._next_stamped()
        now = self.clock_ns()
        if self._next_ns is None:
            self._next_ns = now
        self._next_ns += self.period_ns
        wait = self._next_ns - now
        if wait > 0:
            time.sleep(wait / NS)
        else:
            self._next_ns = now  # fell behind: go on from here, no burst
        t = self.clock_ns()
        with self._lock:
            fresh, self._newest = self._newest, {}
        events: list[Event] = []
        poses: list[BodyPose] = []
        stamps: list[int] = []
        for cell in self.bodies:
            got = fresh.get(cell)
            if got is None:
                self._presence.seen(t, cell, False, events)
                continue
            self._presence.seen(t, cell, True, events)
            stamp, (x, y, th) = got
            poses.append(BodyPose(cell, x, y, th))
            if stamp > 0:
                stamps.append(stamp)
        latency = self.wall_ns() - min(stamps) if stamps else 0
        self.seq += 1
        frame = TrackerFrame(t, self.seq, tuple(poses), latency if 0 <= latency < LATENCY_PLAUSIBLE_NS else 0)
        return frame, events

    def _ready(self) -> int | None:
        """The oldest capture whose bodies all came, or whose missing bodies will not come (see the docstring)."""
        if not self._by_stamp:
            return None
        oldest = min(self._by_stamp)
        got = self._by_stamp[oldest]
        if all(cell in got or self._newest_stamp.get(cell, -1) > oldest for cell in self.bodies):
            return oldest
        since = self._superseded.get(oldest)
        return oldest if since is not None and time.monotonic() - since >= STAMP_GRACE_S else None

    def _next_stamped(self) -> tuple[TrackerFrame | None, list[Event]]:
        with self._came:
            deadline = time.monotonic() + STAMP_WAIT_S
            while (stamp := self._ready()) is None:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None, []
                # Woken by each pose; a capture waiting out its grace needs no pose to become ready.
                self._came.wait(min(left, STAMP_GRACE_S / 2) if self._superseded else left)
            got = self._by_stamp.pop(stamp)
            self._superseded.pop(stamp, None)
            # Captures older than this one that come late are dropped: the cell clock only moves forward.
            self._last_stamp = stamp
        events: list[Event] = []
        for cell in self.bodies:
            self._presence.seen(stamp, cell, cell in got, events)
        poses = tuple(BodyPose(cell, *got[cell]) for cell in self.bodies if cell in got)
        self.seq = max(self.seq + 1, round(stamp / self.period_ns))
        latency = self.wall_ns() - stamp
        frame = TrackerFrame(stamp, self.seq, poses, latency if 0 <= latency < LATENCY_PLAUSIBLE_NS else 0)
        return frame, events

    def close(self) -> None:
        """Undeclare and close the session."""
        for entity in reversed(self._declared):
            entity.undeclare()
        self._declared.clear()
        self.session.close()
