"""From (primitive, d, sensed part pose) to both robots' schedules with one common push start time.

Each robot's schedule (PHYSICS.md §5.3, §6.2):
1. out: radially away from the sensed COM to the transition circle R_c = part circumradius + r + margin;
2. arc: along the circle to the ray of its pre-approach point, in the direction that keeps the two robots'
   arcs apart when one exists (otherwise the second robot waits until the first has left the circle);
3. in: to the pre-approach point B_j = A_j − lead_in · u_j, then straight along u_j to the approach pose A_j,
   δ_a short of the part, so the robot arrives facing its push heading;
4. hold at A_j until the common push start t_push = the later robot's arrival + slack;
5. push: straight along u_j at Table I's speed for δ_a / cos φ_j + d (robot travel d after contact);
6. retreat: backwards along −u_j.
Corners get a turning hold. Transitions are checked to keep the robot disk clear of the sensed part.

Pure: the current time is an argument; the result holds nothing but the two schedules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from executor.profile import Trapezoid
from messages.control import Event, Schedule, Segment, SegmentKind
from messages.scenario import Scenario
from planner.primitives import PartGeometry, PrimitiveGeometry
from sim_backend.mechanics.geometry import closest_boundary_points, transform_points
from sim_backend.mechanics.small_linalg import F64

NS = 1_000_000_000


class PlanningError(ValueError):
    """No schedule satisfies the constraints (a transition would touch the part, a speed is infeasible …)."""


@dataclass(frozen=True)
class PrimitivePlan:
    """Both robots' schedules for one primitive.

    Attributes:
        schedules: one per robot, sharing `t0_ns` and the push start.
        push_start_s: push start relative to t0 [s], the same for both robots.
        push_end_s: end of the later push [s].
        approach: `(2, 2)` approach centres A_j [m; world].
        headings: `(2,)` push headings [rad; world].
        circle_radius_m: transition circle radius [m].
        events: limits applied while planning.
    """

    schedules: tuple[Schedule, Schedule]
    push_start_s: float
    push_end_s: float
    approach: tuple[tuple[float, float], tuple[float, float]]
    headings: tuple[float, float]
    circle_radius_m: float
    events: tuple[Event, ...]


def push_speed_cap(scenario: Scenario) -> float:
    """Largest push speed that keeps Eq. 8 for the scenario's smallest μ_s (the form of `phi.eq8_form`) [m/s]."""
    phi = scenario.phi
    c = phi.eq8_factor * (2.0 if phi.eq8_form == "energy" else 1.0)
    return math.sqrt(c * scenario.errors.E_t_m * scenario.mechanics.g_m_s2 * scenario.friction.mu_s_range[0])


def _wrap(a: float) -> float:
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


class _Builder:
    """Appends contiguous segments for one robot."""

    def __init__(self, x: float, y: float, facing: float) -> None:
        self.segments: list[Segment] = []
        self.t = 0.0
        self.x, self.y, self.facing = x, y, facing

    def turn_to(self, facing: float, rate: float) -> None:
        delta = abs(_wrap(facing - self.facing))
        if delta > 1e-6:
            self.hold(delta / rate, facing)

    def hold(self, duration: float, facing: float | None = None) -> None:
        if duration <= 0.0:
            return
        heading = self.facing if facing is None else facing
        self.segments.append(
            Segment(SegmentKind.HOLD, self.t, duration, self.x, self.y, heading_rad=heading, length_m=0.0)
        )
        self.t += duration
        self.facing = heading

    def line(
        self, x: float, y: float, speed: float, accel: float, *, reverse: bool = False, push: bool = False
    ) -> None:
        length = math.hypot(x - self.x, y - self.y)
        if length < 1e-9:
            return
        heading = math.atan2(y - self.y, x - self.x)
        duration = Trapezoid(length, speed, accel).duration_s
        self.segments.append(
            Segment(
                SegmentKind.LINE,
                self.t,
                duration,
                self.x,
                self.y,
                heading_rad=heading,
                length_m=length,
                speed_m_s=speed,
                accel_m_s2=accel,
                reverse=reverse,
                push=push,
            )
        )
        self.t += duration
        self.x, self.y = x, y
        self.facing = heading + (math.pi if reverse else 0.0)

    def arc(self, cx: float, cy: float, radius: float, end_angle: float, turn: int, speed: float, accel: float) -> None:
        start = math.atan2(self.y - cy, self.x - cx)
        sweep = (end_angle - start) % (2.0 * math.pi) if turn > 0 else (start - end_angle) % (2.0 * math.pi)
        length = radius * sweep
        if length < 1e-9:
            return
        duration = Trapezoid(length, speed, accel).duration_s
        self.segments.append(
            Segment(
                SegmentKind.ARC,
                self.t,
                duration,
                cx,
                cy,
                length_m=length,
                radius_m=radius,
                start_angle_rad=start,
                turn=turn,
                speed_m_s=speed,
                accel_m_s2=accel,
            )
        )
        self.t += duration
        self.x, self.y = cx + radius * math.cos(end_angle), cy + radius * math.sin(end_angle)
        self.facing = end_angle + turn * 0.5 * math.pi


def _arc_interval(start: float, end: float, turn: int) -> tuple[float, float]:
    """(start, sweep ≥ 0) of an arc as an interval on the circle, counter-clockwise from `start`."""
    if turn > 0:
        return start, (end - start) % (2.0 * math.pi)
    return end, (start - end) % (2.0 * math.pi)


def _intervals_overlap(a: tuple[float, float], b: tuple[float, float], margin: float) -> bool:
    """Whether two CCW arcs (start, sweep), each widened by `margin` radians on both sides, intersect."""
    (s1, w1), (s2, w2) = a, b
    s1, w1, s2, w2 = s1 - margin, w1 + 2.0 * margin, s2 - margin, w2 + 2.0 * margin
    two_pi = 2.0 * math.pi
    return (s2 - s1) % two_pi <= w1 or (s1 - s2) % two_pi <= w2


def plan_primitive(
    scenario: Scenario,
    part: PartGeometry,
    prim: PrimitiveGeometry,
    distance_m: float,
    sensed_part: tuple[float, float, float],
    robot_poses: tuple[tuple[float, float, float], tuple[float, float, float]],
    t_now_ns: int,
    robot_ids: tuple[str, str] = ("r1", "r2"),
) -> PrimitivePlan:
    """Schedules for both robots to execute `prim` for robot travel `distance_m` from the sensed part pose.

    Args:
        scenario: the cell (control settings, robot radius, Φ thresholds for the speed cap).
        part: part geometry.
        prim: the primitive.
        distance_m: robot travel after contact d [m].
        sensed_part: sensed part pose (x, y, θ) [m, m, rad].
        robot_poses: current robot poses (x, y, ψ).
        t_now_ns: the planning time, which becomes both schedules' t0 [ns].
        robot_ids: robot ids.

    Raises:
        PlanningError: a transition would bring a robot within its radius of the part, or d ≤ 0.
    """
    if not distance_m > 0.0:
        msg = f"push distance must be > 0 m, got {distance_m}"
        raise PlanningError(msg)
    ctl = scenario.control
    r = scenario.robot.radius_m
    px, py, pth = sensed_part
    c, s = math.cos(pth), math.sin(pth)

    def world(p: F64) -> tuple[float, float]:
        return px + c * float(p[0]) - s * float(p[1]), py + s * float(p[0]) + c * float(p[1])

    events: list[Event] = []
    cap = push_speed_cap(scenario)
    speeds = []
    for j in range(2):
        v = float(prim.speeds[j])
        if v > cap:
            events.append(
                Event(
                    t_now_ns,
                    "executor.sequencer",
                    "speed_limit",
                    f"{robot_ids[j]}: Table I speed {v:.3f} m/s capped to {cap:.3f} m/s (Eq. 8)",
                )
            )
            v = cap
        speeds.append(v)
    radius = part.circumradius_m + r + ctl.clearance_margin_m
    headings, approach, pre, push_len = [], [], [], []
    for j in range(2):
        u = prim.headings[j]
        heading = math.atan2(s * u[0] + c * u[1], c * u[0] - s * u[1])
        cos_phi = float(u @ prim.normals[j])
        start = prim.start_centres[j] - (ctl.approach_gap_m / cos_phi) * u
        headings.append(heading)
        approach.append(world(start))
        pre.append(world(start - ctl.lead_in_m * u))
        push_len.append(ctl.approach_gap_m / cos_phi + distance_m)

    # Arc directions: keep the two robots' arcs apart if possible, else the second waits for the first.
    starts = [math.atan2(robot_poses[j][1] - py, robot_poses[j][0] - px) for j in range(2)]
    ends = [math.atan2(pre[j][1] - py, pre[j][0] - px) for j in range(2)]
    margin = 2.0 * r / radius
    best: tuple[float, tuple[int, int], bool] | None = None
    for t1 in (1, -1):
        for t2 in (1, -1):
            arcs = [_arc_interval(starts[0], ends[0], t1), _arc_interval(starts[1], ends[1], t2)]
            length = max(arcs[0][1], arcs[1][1])
            clash = _intervals_overlap(arcs[0], arcs[1], margin)
            key = (1.0 if clash else 0.0, length)
            if best is None or key < (1.0 if best[2] else 0.0, best[0]):
                best = (length, (t1, t2), clash)
    assert best is not None
    turns, clash = best[1], best[2]

    builders = []
    for j in range(2):
        x0, y0, psi0 = robot_poses[j]
        b = _Builder(x0, y0, psi0)
        ang = starts[j]
        out = (px + radius * math.cos(ang), py + radius * math.sin(ang))
        outward = math.atan2(out[1] - y0, out[0] - x0)
        b.turn_to(outward, ctl.turn_rate_rad_s)
        b.line(*out, ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
        b.turn_to(ang + turns[j] * 0.5 * math.pi, ctl.turn_rate_rad_s)
        builders.append(b)
    if clash:
        # The first robot finishes its arc before the second enters the circle.
        first = builders[0]
        first.arc(px, py, radius, ends[0], turns[0], ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
        builders[1].hold(max(0.0, first.t - builders[1].t))
        builders[1].arc(px, py, radius, ends[1], turns[1], ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
    else:
        for j, b in enumerate(builders):
            b.arc(px, py, radius, ends[j], turns[j], ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
    for j, b in enumerate(builders):
        into = math.atan2(pre[j][1] - b.y, pre[j][0] - b.x)
        b.turn_to(into, ctl.turn_rate_rad_s)
        b.line(*pre[j], ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
        b.turn_to(headings[j], ctl.turn_rate_rad_s)
        b.line(*approach[j], ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
    _check_clear(scenario, part, sensed_part, builders, robot_ids)

    push_start = max(b.t for b in builders) + ctl.start_slack_s
    push_end = 0.0
    for j, b in enumerate(builders):
        b.hold(push_start - b.t, headings[j])
        end = (
            approach[j][0] + push_len[j] * math.cos(headings[j]),
            approach[j][1] + push_len[j] * math.sin(headings[j]),
        )
        b.line(*end, speeds[j], ctl.accel_m_s2, push=True)
        push_end = max(push_end, b.t)
        back = (end[0] - ctl.retreat_m * math.cos(headings[j]), end[1] - ctl.retreat_m * math.sin(headings[j]))
        b.line(*back, ctl.transit_speed_m_s, ctl.accel_m_s2, reverse=True)
    schedules = tuple(
        Schedule(
            robot=robot_ids[j],
            primitive=prim.name,
            distance_m=distance_m,
            t0_ns=t_now_ns,
            segments=tuple(builders[j].segments),
        )
        for j in range(2)
    )
    return PrimitivePlan(
        schedules=(schedules[0], schedules[1]),
        push_start_s=push_start,
        push_end_s=push_end,
        approach=(approach[0], approach[1]),
        headings=(headings[0], headings[1]),
        circle_radius_m=radius,
        events=tuple(events),
    )


def sample_path(segments: list[Segment] | tuple[Segment, ...], spacing_m: float = 0.02) -> F64:
    """Points along the moving segments, `(n, 2)` [m]."""
    from executor.trajectory import segment_point

    pts = []
    for seg in segments:
        if seg.kind is SegmentKind.HOLD:
            pts.append((seg.x_m, seg.y_m))
            continue
        n = max(2, math.ceil(seg.length_m / spacing_m) + 1)
        for k in range(n):
            x, y, _ = segment_point(seg, seg.length_m * k / (n - 1))
            pts.append((x, y))
    return np.array(pts).reshape(-1, 2)


def _check_clear(
    scenario: Scenario,
    part: PartGeometry,
    sensed_part: tuple[float, float, float],
    builders: list[_Builder],
    robot_ids: tuple[str, str],
) -> None:
    """Every transition point keeps the robot disk clear of the sensed part."""
    verts = transform_points(np.array([sensed_part]), part.vertices[None])
    # The approach run ends δ_a from the part by construction; anything closer than half of it is a clash.
    clearance = min(0.01, 0.5 * scenario.control.approach_gap_m)
    limit = scenario.robot.radius_m + clearance
    for j, b in enumerate(builders):
        pts = sample_path(b.segments)
        cp = closest_boundary_points(verts, pts[None])
        gap = np.where(cp.inside[0], -cp.distance[0], cp.distance[0])
        worst = int(np.argmin(gap))
        if gap[worst] < limit:
            msg = (
                f"{robot_ids[j]}: transition passes {gap[worst] - scenario.robot.radius_m:+.3f} m from the part at "
                f"({pts[worst, 0]:.3f}, {pts[worst, 1]:.3f}); it needs {limit - scenario.robot.radius_m:.3f} m"
            )
            raise PlanningError(msg)
