"""Commands to the bases, robot schedules and events.

A `Schedule` is the whole plan one robot executes for one primitive: a sequence of path segments in the world
frame with time laws, anchored at a common start time shared by both robots. It holds no other robot's state:
during a primitive each robot closes the loop on its own pose only (the paper's open-loop execution).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar


@dataclass(frozen=True)
class WheelCommand:
    """Wheel speeds for one differential-drive base: what was sent, and what it was computed from.

    Version 2 added the inputs, so that a log can re-execute every control tick (`tandem replay --check`).

    Attributes:
        robot: robot id.
        t_ns: time the command was computed [ns; controller clock].
        left_m_s: left wheel ground speed [m/s].
        right_m_s: right wheel ground speed [m/s].
        tick: a control tick computed it (False: a stop sent outside a tick: e-stop, watchdog, exit).
        frame_seq: the tracker frame that triggered the tick (−1 outside ticks).
        schedule_t0_ns: start time of the schedule in effect (−1: none).
        reason: why the base was stopped ("" when it was following or idle).
    """

    VERSION: ClassVar[int] = 2

    robot: str
    t_ns: int
    left_m_s: float
    right_m_s: float
    tick: bool = False
    frame_seq: int = -1
    schedule_t0_ns: int = -1
    reason: str = ""


class SegmentKind(StrEnum):
    """Shape of a schedule segment."""

    LINE = "line"
    ARC = "arc"
    HOLD = "hold"
    TURN = "turn"


@dataclass(frozen=True)
class Segment:
    """One piece of a robot's path, traversed by the robot centre with a trapezoidal speed law.

    Attributes:
        kind: line, arc, hold, or turn (in place, at a constant rate, the shorter way from `start_angle_rad`
            to `heading_rad`).
        start_s: start time relative to the schedule's `t0_ns` [s].
        duration_s: duration [s].
        x_m, y_m: start point of the robot centre (line, hold, turn) or the arc's centre (arc) [m; world].
        heading_rad: line direction of travel, the hold heading, or a turn's final heading [rad].
        length_m: line length, or arc length [m].
        radius_m: arc radius [m] (0 otherwise).
        start_angle_rad: arc: angle of the start point seen from the centre; turn: the initial heading [rad].
        turn: arc: +1 counter-clockwise, −1 clockwise.
        speed_m_s: cruise speed [m/s].
        accel_m_s2: acceleration and deceleration [m/s²].
        reverse: the robot drives backwards (faces against the direction of travel).
        push: this segment pushes the part (the primitive proper).
    """

    kind: SegmentKind
    start_s: float
    duration_s: float
    x_m: float
    y_m: float
    heading_rad: float = 0.0
    length_m: float = 0.0
    radius_m: float = 0.0
    start_angle_rad: float = 0.0
    turn: int = 1
    speed_m_s: float = 0.0
    accel_m_s2: float = 0.0
    reverse: bool = False
    push: bool = False


@dataclass(frozen=True)
class Schedule:
    """Everything one robot executes for one primitive.

    Attributes:
        robot: robot id.
        primitive: primitive name.
        distance_m: push distance d [m].
        t0_ns: common start time of both robots' schedules [ns; shared clock].
        segments: the segments in order; each starts where the previous ended.
        session: the coordinator's session (`messages.freshness.new_session`; 0: before sessions, version 1).
        seq: this schedule's number in the session, growing: a daemon refuses one it already had (a replay).
    """

    VERSION: ClassVar[int] = 2
    READS: ClassVar[tuple[int, ...]] = (1,)

    robot: str
    primitive: str
    distance_m: float
    t0_ns: int
    segments: tuple[Segment, ...]
    session: int = 0
    seq: int = 0

    @property
    def duration_s(self) -> float:
        """Time from t0 to the end of the last segment [s]."""
        last = self.segments[-1]
        return last.start_s + last.duration_s


@dataclass(frozen=True)
class Event:
    """Something the system did that a user should see (a limit that bit, a stale input, a stop).

    Attributes:
        t_ns: when [ns; the clock of the component that raised it].
        source: component (`executor.r1`, `estimator.part`, `world` …).
        kind: short machine-readable kind (`speed_limit`, `wheel_saturation`, `outlier`, `stale` …).
        detail: human-readable detail.
    """

    VERSION: ClassVar[int] = 1

    t_ns: int
    source: str
    kind: str
    detail: str
