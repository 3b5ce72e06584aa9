"""Evaluate a `Schedule` at a time: where the robot centre should be, how fast, and which way it faces."""

from __future__ import annotations

import math
from dataclasses import dataclass

from executor.profile import Trapezoid, trapezoid_at
from geometry.se2 import wrap_angle
from geometry.units import NS
from messages.control import Schedule, Segment, SegmentKind


@dataclass(frozen=True)
class Reference:
    """The reference of one robot at one instant.

    Attributes:
        x_m, y_m: robot centre [m; world].
        vx_m_s, vy_m_s: centre velocity [m/s; world].
        facing_rad: the heading the robot should have (against the motion when reversing) [rad].
        facing_rate_rad_s: its rate of change (an arc's v/R) [rad/s].
        reverse: the robot drives backwards.
        segment: index of the active segment (−1 before the schedule starts, len(segments) after it ends).
        push: the active segment is the push of the primitive.
        done: the schedule has ended (the reference holds the final point).
    """

    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    facing_rad: float
    facing_rate_rad_s: float
    reverse: bool
    segment: int
    push: bool
    done: bool


def segment_profile(seg: Segment) -> Trapezoid:
    """The speed law of a moving segment."""
    return Trapezoid(seg.length_m, seg.speed_m_s, seg.accel_m_s2)


def segment_point(seg: Segment, s_m: float) -> tuple[float, float, float]:
    """(x, y, direction of travel) after travelling `s_m` along the segment."""
    if seg.kind is SegmentKind.LINE:
        c, s = math.cos(seg.heading_rad), math.sin(seg.heading_rad)
        return seg.x_m + s_m * c, seg.y_m + s_m * s, seg.heading_rad
    if seg.kind is SegmentKind.ARC:
        ang = seg.start_angle_rad + seg.turn * s_m / seg.radius_m
        x = seg.x_m + seg.radius_m * math.cos(ang)
        y = seg.y_m + seg.radius_m * math.sin(ang)
        return x, y, ang + seg.turn * 0.5 * math.pi
    return seg.x_m, seg.y_m, seg.heading_rad


def segment_end(seg: Segment) -> tuple[float, float, float]:
    """End point and final direction of travel of a segment."""
    return segment_point(seg, seg.length_m)


def _facing(direction: float, reverse: bool) -> float:
    return direction + math.pi if reverse else direction


RefValues = tuple[float, float, float, float, float, float, bool, int, bool, bool]
"""The fields of a `Reference`, in order, as a plain tuple."""


def reference(schedule: Schedule, t_ns: int) -> Reference:
    """The reference of `schedule` at time `t_ns` (holds the first point before it starts, the last after)."""
    return Reference(*reference_values(schedule, t_ns))


def reference_values(schedule: Schedule, t_ns: int) -> RefValues:
    """`reference` as a tuple of its fields: the per-tick path, which builds no object."""
    tau = (t_ns - schedule.t0_ns) / NS
    segs = schedule.segments
    first = segs[0]
    if tau < first.start_s:
        x, y, d = segment_point(first, 0.0)
        facing = first.start_angle_rad if first.kind is SegmentKind.TURN else _facing(d, first.reverse)
        return (x, y, 0.0, 0.0, facing, 0.0, first.reverse, -1, False, False)
    for i, seg in enumerate(segs):
        start = seg.start_s
        if tau <= start + seg.duration_s:
            local = tau - start
            kind = seg.kind
            if kind is SegmentKind.HOLD:
                return (seg.x_m, seg.y_m, 0.0, 0.0, seg.heading_rad, 0.0, seg.reverse, i, seg.push, False)
            if kind is SegmentKind.TURN:
                sweep = wrap_angle(seg.heading_rad - seg.start_angle_rad)
                rate = sweep / seg.duration_s if seg.duration_s > 0.0 else 0.0
                facing = seg.start_angle_rad + rate * local
                return (seg.x_m, seg.y_m, 0.0, 0.0, facing, rate, seg.reverse, i, seg.push, False)
            s_m, v = trapezoid_at(seg.length_m, seg.speed_m_s, seg.accel_m_s2, local)
            x, y, d = segment_point(seg, s_m)
            rate = seg.turn * v / seg.radius_m if kind is SegmentKind.ARC else 0.0
            return (
                x,
                y,
                v * math.cos(d),
                v * math.sin(d),
                _facing(d, seg.reverse),
                rate,
                seg.reverse,
                i,
                seg.push,
                False,
            )
    last = segs[-1]
    x, y, d = segment_end(last)
    return (x, y, 0.0, 0.0, _facing(d, last.reverse), 0.0, last.reverse, len(segs), False, True)
