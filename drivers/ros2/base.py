"""A ROS 2 diff-drive base (`diff_drive_controller`) reached over Zenoh: the `ros2` protocol.

The "port" of a ROS 2 base is a URL naming where its graph is and how it speaks:

    ros2:/r1?connect=tcp/10.0.0.5:7447&dialect=rmw_zenoh&domain=0&cmd=stamped&wheel_base_m=0.235

- the path is the robot's namespace: commands go to `<ns>/cmd_vel`, odometry comes from `<ns>/odom` (or the
  topics `cmd_vel=` and `odom=` name);
- `connect`: the Zenoh router of the robot's graph (`rmw_zenohd`, or zenoh-bridge-ros2dds's), default
  `tcp/127.0.0.1:7447`;
- `dialect`: `rmw_zenoh` (keys with the type hash, the 33-byte attachment, liveliness tokens so `ros2 topic
  list` shows this node) or `bridge` (zenoh-bridge-ros2dds: the topic's name as the key, no attachment);
- `cmd`: `stamped` (`TwistStamped`, what `diff_drive_controller` takes since Jazzy) or `twist`;
- `wheel_base_m`: converts wheel speeds to the Twist's v, ω and back (the scenario's, by default the Create 2's).

What the Create 2 driver guarantees holds here too: nothing is sent before `wake()`; a dead-man sends zero when no
command came for 0.2 s (a diff-drive controller brakes by itself after 0.5 s without one, too late for a push);
`close()` always sends zero first. Odometry messages are the sensor frames: their twist, taken back to wheel
speeds, is integrated into wheel travel between their stamps.
"""

from __future__ import annotations

import collections
import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self
from urllib.parse import parse_qs, urlsplit

from drivers.base import (
    BaseCounters,
    BaseMode,
    DifferentialBase,
    LinkState,
    OdometrySample,
    SerialTap,
    WheelLimits,
)
from drivers.errors import NotConnectedError, PortOpenError
from drivers.ros2.bridge import bridge_key
from drivers.ros2.messages import (
    ODOMETRY,
    TWIST,
    TWIST_STAMPED,
    MessageFormatError,
    decode_odometry,
    encode_twist,
    encode_twist_stamped,
)
from drivers.ros2.node import graph_session, has_attachment
from drivers.ros2.rmw_zenoh import Attachment, Node, gid_of, qos_chunk, topic_key

NS = 1_000_000_000
DEADMAN_S = 0.2
"""Zero is sent when no drive command came for this long [s] (the Create 2 driver's dead-man)."""
MAX_SPEED_M_S = 1.0
"""The largest wheel speed sent [m/s]: the follower saturates at the scenario's `base.wheel_speed_max_m_s`,
and a scenario asking for more than this is warned about by the daemon."""
RESOLUTION_M_S = 1e-4
"""Commands are rounded to 0.1 mm/s, so a replay re-quantises exactly what was sent."""
DIALECTS = ("rmw_zenoh", "bridge")


@dataclass(frozen=True)
class Ros2Port:
    """A parsed `ros2:` URL (see the module docstring)."""

    namespace: str
    connect: tuple[str, ...]
    dialect: str
    domain: int
    stamped: bool
    wheel_base_m: float
    cmd_topic: str
    odom_topic: str

    @classmethod
    def parse(cls, port: str) -> Ros2Port:
        """Parse a port URL (a bare path is a namespace with every default).

        Raises:
            ValueError: an unknown key or a value out of range, naming it.
        """
        parts = urlsplit(port)
        if parts.scheme not in ("", "ros2"):
            msg = f"ROS 2 port {port!r}: the scheme must be ros2: (got {parts.scheme!r})"
            raise ValueError(msg)
        query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        known = {"connect", "dialect", "domain", "cmd", "wheel_base_m", "cmd_vel", "odom"}
        unknown = sorted(set(query) - known)
        if unknown:
            msg = f"ROS 2 port {port!r}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})"
            raise ValueError(msg)
        ns = "/" + (parts.netloc + parts.path).strip("/")
        dialect = query.get("dialect", "rmw_zenoh")
        if dialect not in DIALECTS:
            msg = f"ROS 2 port {port!r}: dialect must be one of {', '.join(DIALECTS)}, got {dialect!r}"
            raise ValueError(msg)
        cmd = query.get("cmd", "stamped")
        if cmd not in ("stamped", "twist"):
            msg = f"ROS 2 port {port!r}: cmd must be stamped or twist, got {cmd!r}"
            raise ValueError(msg)
        try:
            domain = int(query.get("domain", "0"))
            wheel_base = float(query.get("wheel_base_m", "0.235"))
        except ValueError as err:
            msg = f"ROS 2 port {port!r}: {err}"
            raise ValueError(msg) from err
        if not 0 <= domain <= 232:
            msg = f"ROS 2 port {port!r}: domain must be 0…232, got {domain}"
            raise ValueError(msg)
        if not (math.isfinite(wheel_base) and 0.05 <= wheel_base <= 2.0):
            msg = f"ROS 2 port {port!r}: wheel_base_m must be 0.05…2 m, got {wheel_base}"
            raise ValueError(msg)
        base = ns.rstrip("/")
        return cls(
            namespace=ns,
            connect=tuple(filter(None, query.get("connect", "tcp/127.0.0.1:7447").split(","))),
            dialect=dialect,
            domain=domain,
            stamped=cmd == "stamped",
            wheel_base_m=wheel_base,
            cmd_topic=query.get("cmd_vel", f"{base}/cmd_vel"),
            odom_topic=query.get("odom", f"{base}/odom"),
        )

    @property
    def cmd_type(self) -> str:
        """The command's ROS 2 type."""
        return TWIST_STAMPED if self.stamped else TWIST

    def key(self, topic: str, ros_type: str) -> str:
        """The Zenoh key of `topic` in this port's dialect."""
        return topic_key(self.domain, topic, ros_type) if self.dialect == "rmw_zenoh" else bridge_key(topic)


class Ros2Base(DifferentialBase):
    """A `diff_drive_controller` base over Zenoh (see the module docstring)."""

    PROTOCOL = "ros2"

    def __init__(
        self,
        port: str,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
        tap: SerialTap | None = None,
    ) -> None:
        """Parse `port`; no I/O happens before `wake()`.

        Args:
            port: the `ros2:` URL.
            clock_ns: the monotonic clock of the dead-man and of the odometry samples [ns].
            wall_ns: the wall clock of the commands' stamps and attachments [ns since the Unix epoch].
            tap: sees every command's and odometry's bytes, as a serial driver's raw traffic.

        Raises:
            ValueError: `port` is not a valid `ros2:` URL.
        """
        self.port = port
        self.url = Ros2Port.parse(port)
        self._clock_ns, self._wall_ns, self._tap = clock_ns, wall_ns, tap
        self._state = LinkState.CLOSED
        self._session: Any = None
        self._publisher: Any = None
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self._inbox: collections.deque[bytes] = collections.deque(maxlen=1000)
        self._sequence = 0
        self._gid = b"\0" * 16
        self._last_drive_ns: int | None = None
        self._moving = False
        self._last_odom: tuple[int, float, float] | None = None  # (stamp ns, v, ω)
        self._travel = [0.0, 0.0]
        self._frames = 0
        self._rejected = 0
        self.deadman_stops = 0

    # -- class-level facts ----------------------------------------------------------------------------------

    @classmethod
    def for_port(cls, port: str, *, mode: BaseMode = "safe", tap: SerialTap | None = None) -> Self:
        """A driver for the ROS 2 base of `port` (`mode` has no meaning for a ROS 2 base)."""
        return cls(port, tap=tap)

    @classmethod
    def wheel_limits(cls) -> WheelLimits:
        """1 m/s, in steps of 0.1 mm/s (a Twist carries doubles; the scenario's limit is the follower's)."""
        return WheelLimits(MAX_SPEED_M_S, RESOLUTION_M_S)

    @classmethod
    def quantize(cls, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """Clamped to ±1 m/s and rounded to 0.1 mm/s (plus zero: `-0.0` is sent as 0)."""
        if not (math.isfinite(left_m_s) and math.isfinite(right_m_s)):
            msg = f"wheel speeds must be finite, got ({left_m_s}, {right_m_s})"
            raise ValueError(msg)

        def one(v: float) -> float:
            steps = round(max(-MAX_SPEED_M_S, min(MAX_SPEED_M_S, v)) / RESOLUTION_M_S)
            return steps * RESOLUTION_M_S + 0.0

        return one(left_m_s), one(right_m_s)

    # -- the link -----------------------------------------------------------------------------------------

    def wake(self) -> None:
        """Open the Zenoh session, declare the command publisher and the odometry subscriber, and (rmw_zenoh)
        the liveliness tokens of a node `tandem_<ns>` with them; then send zero.

        Raises:
            PortOpenError: no router at `connect` answered within 2 s.
        """
        if self._state is LinkState.CONNECTED:
            return
        url = self.url
        try:
            session = graph_session(url.connect)
        except ConnectionError as err:
            raise PortOpenError(self.port, str(err)) from err
        self._session = session
        self._publisher = session.declare_publisher(url.key(url.cmd_topic, url.cmd_type))
        self._declared.append(session.declare_subscriber(url.key(url.odom_topic, ODOMETRY), self._on_odometry))
        if url.dialect == "rmw_zenoh":
            node = Node(url.domain, str(session.zid()), 0, "tandem_" + url.namespace.strip("/").replace("/", "_"))
            publisher = node.endpoint_token(True, 1, url.cmd_topic, url.cmd_type, qos_chunk(10))
            subscription = node.endpoint_token(False, 2, url.odom_topic, ODOMETRY, qos_chunk(10))
            self._gid = gid_of(publisher)
            for token in (node.token(), publisher, subscription):
                self._declared.append(session.liveliness().declare_token(token))
        self._state = LinkState.CONNECTED
        self.drive(0.0, 0.0)

    def _on_odometry(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        if self.url.dialect == "rmw_zenoh" and not has_attachment(sample):
            with self._lock:
                self._rejected += 1
            return
        with self._lock:
            self._inbox.append(data)

    def drive(self, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """Send the wheel speeds as a Twist: v = (l + r)/2, ω = (r − l)/b.

        Raises:
            NotConnectedError: not woken, or closed.
            ValueError: a speed is not finite.
        """
        left, right = self.quantize(left_m_s, right_m_s)
        if self._state is not LinkState.CONNECTED or self._publisher is None:
            raise NotConnectedError(self.port, self._state.value)
        v, w = 0.5 * (left + right), (right - left) / self.url.wheel_base_m
        now_wall = self._wall_ns()
        data = encode_twist_stamped(v, w, now_wall, "base_link") if self.url.stamped else encode_twist(v, w)
        if self.url.dialect == "rmw_zenoh":
            self._sequence += 1
            self._publisher.put(data, attachment=Attachment(self._sequence, now_wall, self._gid).encode())
        else:
            self._publisher.put(data)
        if self._tap is not None:
            self._tap("tx", data)
        self._last_drive_ns = self._clock_ns()
        self._moving = (left, right) != (0.0, 0.0)
        return left, right

    def stop(self) -> None:
        """Send zero (nothing without a link)."""
        if self._state is LinkState.CONNECTED:
            self.drive(0.0, 0.0)

    def service(self, now_ns: int) -> None:
        """The dead-man: zero when the last non-zero command is older than 0.2 s."""
        last = self._last_drive_ns
        if not self._moving or last is None or now_ns - last < round(DEADMAN_S * NS):
            return
        self.drive(0.0, 0.0)
        self.deadman_stops += 1

    def poll(self) -> list[OdometrySample]:
        """The odometry received since the last call, as wheel travel (integrated between the stamps)."""
        with self._lock:
            batch = list(self._inbox)
            self._inbox.clear()
        out = []
        b = self.url.wheel_base_m
        for data in batch:
            if self._tap is not None:
                self._tap("rx", data)
            try:
                odom = decode_odometry(data)
            except MessageFormatError:
                self._rejected += 1
                continue
            t_ns = odom.pose.t_ns
            if self._last_odom is not None:
                t0, v0, w0 = self._last_odom
                dt = max(0.0, (t_ns - t0) / NS)
                self._travel[0] += (v0 - 0.5 * b * w0) * dt * 1e3
                self._travel[1] += (v0 + 0.5 * b * w0) * dt * 1e3
            self._last_odom = (t_ns, odom.v_m_s, odom.omega_rad_s)
            self._frames += 1
            out.append(OdometrySample(self._clock_ns(), self._travel[0], self._travel[1]))
        return out

    def close(self) -> None:
        """Send zero, undeclare everything and close the session. Idempotent."""
        if self._state is LinkState.CONNECTED:
            with contextlib.suppress(Exception):  # a session already failing: nothing more to stop
                self.drive(0.0, 0.0)
        self._state = LinkState.CLOSED
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):  # closing must not raise
                entity.undeclare()
        self._declared.clear()
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None
                self._publisher = None

    def reconnect(self, now_ns: int, port: str | None = None) -> bool:
        """A Zenoh client re-establishes its link by itself: connected unless closed on purpose.

        Raises:
            NotConnectedError: closed (or never woken): call `wake()`.
        """
        if self._state is LinkState.CLOSED:
            raise NotConnectedError(self.port, self._state.value)
        return self._state is LinkState.CONNECTED

    @property
    def state(self) -> LinkState:
        """The link state."""
        return self._state

    @property
    def counters(self) -> BaseCounters:
        """Odometry messages as frames, refused ones (no attachment, not CDR) as checksum errors, dead-man stops."""
        return BaseCounters(frames=self._frames, checksum_errors=self._rejected, deadman_stops=self.deadman_stops)
