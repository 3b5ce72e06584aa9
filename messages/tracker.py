"""Overhead tracker output: planar poses of named rigid bodies at one instant.

Poses follow `messages.scenario`'s conventions: (x [m], y [m], theta [rad, CCW]) of the body frame in the world.
Timestamps are integer nanoseconds of the clock that produced them (the sim clock in simulation, the tracker's
clock on hardware); a frame carries its own clock's time so consumers never read a wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar


@dataclass(frozen=True)
class BodyPose:
    """One tracked body.

    Attributes:
        name: body name (`part`, `r1`, `r2` in a cell).
        x_m: x of the body frame [m; world].
        y_m: y of the body frame [m; world].
        theta_rad: orientation [rad; CCW, not unwrapped].
    """

    name: str
    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class TrackerFrame:
    """All bodies seen at one instant; a body missing from `bodies` was not seen.

    Version 2 added `latency_ns`, version 3 `session`; older frames (older logs) read with them 0.

    Attributes:
        t_ns: capture time [ns; tracker or sim clock].
        seq: frame counter of the source.
        bodies: the bodies seen.
        latency_ns: how long after its capture the source published the frame, as the source measured it on
            its own clock [ns]; 0 when it cannot tell (a bridge that stamps frames on arrival: the time from the
            cameras to the bridge is then only found by `tandem calibrate`).
        session: the publisher's session (`messages.freshness.new_session`): with `seq`, what tells a replayed
            or duplicated frame from a new one; 0 from a source that sets none.
    """

    VERSION: ClassVar[int] = 3
    READS: ClassVar[tuple[int, ...]] = (1, 2)

    t_ns: int
    seq: int
    bodies: tuple[BodyPose, ...]
    latency_ns: int = 0
    session: int = 0

    def get(self, name: str) -> BodyPose | None:
        """The pose of body `name`, or None when it was not seen in this frame."""
        for body in self.bodies:
            if body.name == name:
                return body
        return None
