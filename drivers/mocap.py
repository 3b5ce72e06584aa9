"""A real overhead tracker through the `motioncapture` library (Vicon, OptiTrack, Qualisys, VRPN, NOKOV …).

Rigid bodies are projected to SE(2): position (x, y) of the body frame and the yaw of its quaternion. Frames
are stamped with the bridge's monotonic clock when they arrive (the library gives no capture time), which
makes that clock the cell clock of a hardware run. A body that goes missing is left out of the frame and
reported once (and again when it returns); it is never replaced by its last pose, so consumers see the gap.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from messages.control import Event
from messages.tracker import BodyPose, TrackerFrame

_log = logging.getLogger(__name__)


def yaw_from_quaternion(w: float, x: float, y: float, z: float) -> float:
    """Heading of the body's x axis projected on the floor plane [rad] (a tilted body keeps its heading)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def parse_bodies(text: str) -> dict[str, str]:
    """`part=NAME,r1=NAME,r2=NAME` → {cell body: tracker body name}.

    Raises:
        ValueError: malformed text, naming which item is wrong.
    """
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        cell, sep, name = item.partition("=")
        if not sep or not cell.strip() or not name.strip():
            msg = f"--bodies item {item!r} is not CELL=NAME (e.g. part=lshape)"
            raise ValueError(msg)
        if cell.strip() in out:
            msg = f"--bodies names {cell.strip()!r} twice"
            raise ValueError(msg)
        out[cell.strip()] = name.strip()
    if not out:
        msg = "--bodies is empty; give e.g. part=lshape,r1=robot1,r2=robot2"
        raise ValueError(msg)
    return out


class BodyPresence:
    """Which bodies a tracker source has lost: each loss and each return is reported once, every absent frame
    counted (`missing`), so consumers see the gap rather than a stale pose."""

    def __init__(self, bodies: Mapping[str, str]) -> None:
        self.bodies = dict(bodies)
        self.missing: dict[str, int] = dict.fromkeys(self.bodies, 0)
        self._gone: set[str] = set()

    def seen(self, t_ns: int, cell: str, present: bool, events: list[Event]) -> bool:
        """Note whether `cell` is in the frame of `t_ns`, appending an event when that changed; returns `present`."""
        name = self.bodies[cell]
        if not present:
            self.missing[cell] += 1
            if cell not in self._gone:
                self._gone.add(cell)
                events.append(Event(t_ns, "tracker", "body_missing", f"{cell} ({name!r}) not in the frame"))
            return False
        if cell in self._gone:
            self._gone.discard(cell)
            events.append(Event(t_ns, "tracker", "body_back", f"{cell} ({name!r}) seen again"))
        return True


class MocapSource:
    """Frames from one motion-capture system, for the bodies of one cell."""

    def __init__(
        self,
        system: str,
        config: Mapping[str, str],
        bodies: Mapping[str, str],
        clock_ns: Callable[[], int] = time.monotonic_ns,
        connect: Callable[[str, dict[str, str]], Any] | None = None,
    ) -> None:
        """Connect to the system.

        Args:
            system: library type (`vicon`, `optitrack`, `qualisys`, `vrpn`, `mock` …).
            config: library settings (`hostname` …).
            bodies: cell body → the tracker's rigid-body name.
            clock_ns: stamps frames [ns].
            connect: `motioncapture.connect` (injected for tests of the bridge's own logic).

        Raises:
            ConnectionError: the library could not connect (its message included).
        """
        if connect is None:
            import motioncapture

            connect = motioncapture.connect
        try:
            self._mc = connect(system, dict(config))
        except RuntimeError as err:
            msg = f"motioncapture could not connect to {system!r} with {dict(config)}: {err}"
            raise ConnectionError(msg) from err
        self.bodies = dict(bodies)
        self.clock_ns = clock_ns
        self.seq = 0
        self._presence = BodyPresence(self.bodies)
        self.missing = self._presence.missing

    def close(self) -> None:
        """Nothing to release: the library's connection ends with the object (here for a common interface)."""

    def next_frame(self) -> tuple[TrackerFrame, list[Event]]:
        """Block for the system's next frame; returns it and the bodies that went missing or came back."""
        self._mc.waitForNextFrame()
        t = self.clock_ns()
        rigid = self._mc.rigidBodies
        poses = []
        events: list[Event] = []
        for cell, name in self.bodies.items():
            body = rigid.get(name)
            finite = body is not None and all(math.isfinite(float(v)) for v in body.position)
            if not self._presence.seen(t, cell, finite, events):
                continue
            q = body.rotation
            yaw = yaw_from_quaternion(float(q.w), float(q.x), float(q.y), float(q.z))
            poses.append(BodyPose(cell, float(body.position[0]), float(body.position[1]), yaw))
        self.seq += 1
        return TrackerFrame(t, self.seq, tuple(poses)), events
