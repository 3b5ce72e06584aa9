"""From (primitive, d, sensed part pose) to both robots' schedules with one common push start time.

Each robot's schedule (docs/physics.md §5.3, §6.2):
1. transition to the pre-approach point B_j = A_j − lead_in · u_j, by the first of three routes that is clear:
   direct (straight to B_j; a robot already behind its approach pose on its line, as in a repeated primitive,
   drives straight on); around (along the part's convex hull grown by r + margin, mitred at the corners, in the
   direction that keeps the two robots' routes apart, else the second waits until the first has left); or the
   transition circle R_c = part circumradius + r + margin (radially out, along it, in). Where no route fits, the
   lead-in is shortened (½, then 0) before the plan is refused, and the shortening is an event;
2. straight along u_j to the approach pose A_j, δ_a short of the part, so the robot arrives facing its push
   heading;
3. hold at A_j until the common push start t_push = the later robot's arrival + slack;
4. push: straight along u_j at Table I's speed for δ_a / cos φ_j + d (robot travel d after contact);
5. retreat: backwards along −u_j.
Corners get a turn in place (its own segment, see `_Builder.turn_to`). Routes are checked to keep the robot disks
clear of the sensed part, of each other (direct routes) and of the workspace's obstacles and walls (transition,
push and retreat).

Pure: the current time is an argument; the result holds nothing but the two schedules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point, Polygon
from shapely.geometry.polygon import orient

from executor.errors import PlanningError
from executor.limits import push_speed_cap, transition_radius_m
from executor.profile import Trapezoid
from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.polygon import closest_boundary_points
from geometry.se2 import rotate, to_world, transform_points, wrap_angle
from messages.control import Event, Schedule, Segment, SegmentKind
from messages.scenario import ControlSpec, Scenario
from planner.primitives import PrimitiveGeometry
from planner.workspace import WorkspaceChecker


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


class _Builder:
    """Appends contiguous segments for one robot."""

    def __init__(self, x: float, y: float, facing: float) -> None:
        self.segments: list[Segment] = []
        self.t = 0.0
        self.x, self.y, self.facing = x, y, facing

    def turn_to(self, facing: float, rate: float) -> None:
        # A turn is its own segment with a moving reference heading: a hold whose heading jumps would make the
        # point-offset follower translate the robot (by up to 2ℓ for a half turn) instead of turning it.
        delta = abs(wrap_angle(facing - self.facing))
        if delta > 1e-6:
            self.segments.append(
                Segment(
                    SegmentKind.TURN,
                    self.t,
                    delta / rate,
                    self.x,
                    self.y,
                    heading_rad=facing,
                    length_m=0.0,
                    start_angle_rad=self.facing,
                )
            )
            self.t += delta / rate
            self.facing = facing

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
    checker: WorkspaceChecker | None = None,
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
        checker: the workspace's obstacles and walls, which the robots' whole runs must clear (None: no
            obstacles).

    Raises:
        PlanningError: no transition fits (each tried route and what blocks it is named), or d ≤ 0.
    """
    robot_ids = scenario.robot_ids
    if not distance_m > 0.0:
        msg = f"push distance must be > 0 m, got {distance_m}"
        raise PlanningError(msg)
    ctl = scenario.control

    def world(p: F64) -> tuple[float, float]:
        return to_world(sensed_part, float(p[0]), float(p[1]))

    events: list[Event] = []
    cap = push_speed_cap(scenario)
    # Over the cap, both speeds scale by one factor: the primitive's speed ratio is part of its mechanics.
    scale = min(1.0, cap / prim.speed)
    speeds = []
    for j in range(2):
        v = float(prim.speeds[j])
        if v * scale < v:
            events.append(
                Event(
                    t_now_ns,
                    "executor.sequencer",
                    "speed_limit",
                    f"{robot_ids[j]}: Table I speed {v:.3f} m/s capped to {v * scale:.3f} m/s (Eq. 8)",
                )
            )
        speeds.append(v * scale)
    fractions = [float(f) for f in prim.travel_fractions]
    radius = transition_radius_m(scenario, part)
    headings, approach, push_len, units = [], [], [], []
    for j in range(2):
        u = prim.headings[j]
        wx, wy = rotate(sensed_part[2], float(u[0]), float(u[1]))  # the push direction in the world
        heading = math.atan2(wy, wx)
        cos_phi = float(u @ prim.normals[j])
        start = prim.start_centres[j] - (ctl.approach_gap_m / cos_phi) * u
        headings.append(heading)
        approach.append(world(start))
        units.append((math.cos(heading), math.sin(heading)))
        push_len.append(ctl.approach_gap_m / cos_phi + distance_m * fractions[j])

    hull = transform_points(np.array([sensed_part]), part.vertices[None])[0]
    problems = []
    builders: list[_Builder] | None = None
    # The lead-in lets a robot arrive aligned with its push; where an obstacle leaves no room for it, it is
    # shortened (the robot then turns in place at its approach pose, which the follower handles as well).
    leads = sorted({ctl.lead_in_m, 0.5 * ctl.lead_in_m, 0.0}, reverse=True)
    for lead in leads:
        pre = [(approach[j][0] - lead * units[j][0], approach[j][1] - lead * units[j][1]) for j in range(2)]
        routes = []
        direct = _direct_route(scenario, robot_poses, pre, approach, headings)
        if direct is not None:
            routes.append(("direct", direct))
        routes.append(("around", _hull_route(scenario, robot_poses, pre, approach, headings, hull)))
        routes.append(
            ("circle", _circle_route(scenario, robot_poses, pre, approach, headings, sensed_part[:2], radius))
        )
        # Last, the hull route at half the clearance: between a part and a wall (the T's stem above a bay's
        # fixture) the usual margin can leave a robot a few centimetres short of the room it needs.
        close = 0.5 * ctl.clearance_margin_m
        routes.append(("around close", _hull_route(scenario, robot_poses, pre, approach, headings, hull, close)))
        tag = "" if lead == leads[0] else f" (lead-in {lead:.2f} m)"
        for label, candidate in routes:
            trouble = _route_trouble(
                scenario, part, sensed_part, candidate, robot_ids, checker, approach, headings, push_len
            )
            if trouble is None:
                builders = candidate
                break
            problems.append(f"{label}{tag}: {trouble}")
        if builders is not None:
            if lead != leads[0]:
                events.append(
                    Event(
                        t_now_ns,
                        "executor.sequencer",
                        "lead_in_shortened",
                        f"{prim.name}: no room for the {ctl.lead_in_m:.2f} m lead-in; {lead:.2f} m used",
                    )
                )
            break
    if builders is None:
        msg = "no transition fits: " + "; ".join(problems)
        raise PlanningError(msg)

    push_start = max(b.t for b in builders) + ctl.start_slack_s
    push_end = 0.0
    ends = [
        (approach[j][0] + push_len[j] * math.cos(headings[j]), approach[j][1] + push_len[j] * math.sin(headings[j]))
        for j in range(2)
    ]
    if speeds[0] == speeds[1]:
        for j, b in enumerate(builders):
            b.hold(push_start - b.t, headings[j])
            b.line(*ends[j], speeds[j], ctl.accel_m_s2, push=True)
            push_end = max(push_end, b.t)
    else:
        # Unequal speeds: both robots first close their approach gaps at the faster speed and meet the part
        # together, then push for one common time, each profile the other's scaled by the speed ratio (robot j
        # covers d v_j / v, as the rollout has it); a robot of speed 0 holds at its contact (a pivot).
        for j, b in enumerate(builders):
            b.hold(push_start - b.t, headings[j])
            gap = push_len[j] - distance_m * fractions[j]
            b.line(
                approach[j][0] + gap * math.cos(headings[j]),
                approach[j][1] + gap * math.sin(headings[j]),
                max(speeds),
                ctl.accel_m_s2,
                push=True,
            )
        contact = max(b.t for b in builders)
        duration = Trapezoid(distance_m, max(speeds), ctl.accel_m_s2).duration_s
        for j, b in enumerate(builders):
            b.hold(contact - b.t, headings[j])
            if fractions[j] > 0.0:
                b.line(*ends[j], speeds[j], ctl.accel_m_s2 * fractions[j], push=True)
            b.hold(contact + duration - b.t, headings[j])
            push_end = max(push_end, b.t)
    for j, b in enumerate(builders):
        end = ends[j]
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
        if seg.kind in (SegmentKind.HOLD, SegmentKind.TURN):
            pts.append((seg.x_m, seg.y_m))
            continue
        n = max(2, math.ceil(seg.length_m / spacing_m) + 1)
        for k in range(n):
            x, y, _ = segment_point(seg, seg.length_m * k / (n - 1))
            pts.append((x, y))
    return np.array(pts).reshape(-1, 2)


def _arrive(
    b: _Builder,
    pre: tuple[float, float] | None,
    approach: tuple[float, float],
    heading: float,
    ctl: ControlSpec,
) -> None:
    """The end of every route: to the pre-approach point (unless None), turn to the push heading, lead in."""
    if pre is not None:
        b.turn_to(math.atan2(pre[1] - b.y, pre[0] - b.x), ctl.turn_rate_rad_s)
        b.line(*pre, ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
    b.turn_to(heading, ctl.turn_rate_rad_s)
    b.line(*approach, ctl.transit_speed_m_s, ctl.transit_accel_m_s2)


def _direct_route(
    scenario: Scenario,
    robot_poses: tuple[tuple[float, float, float], tuple[float, float, float]],
    pre: list[tuple[float, float]],
    approach: list[tuple[float, float]],
    headings: list[float],
) -> list[_Builder] | None:
    """Each robot straight to its pre-approach point, then along its heading to the approach pose.

    A robot already on its approach line behind the approach pose (a repeat of the same primitive) drives
    straight on. None when the robots' paths would come within two radii of each other.
    """
    ctl = scenario.control
    builders = []
    for j in range(2):
        x0, y0, psi0 = robot_poses[j]
        b = _Builder(x0, y0, psi0)
        u = (math.cos(headings[j]), math.sin(headings[j]))
        rel = (approach[j][0] - x0, approach[j][1] - y0)
        ahead = rel[0] * u[0] + rel[1] * u[1]
        lateral = abs(rel[0] * u[1] - rel[1] * u[0])
        _arrive(b, pre[j] if not (ahead > 0.0 and lateral < 0.02) else None, approach[j], headings[j], ctl)
        builders.append(b)
    paths = [sample_path(b.segments) if b.segments else np.array([[b.x, b.y]]) for b in builders]
    gaps = np.hypot(paths[0][:, None, 0] - paths[1][None, :, 0], paths[0][:, None, 1] - paths[1][None, :, 1])
    if float(np.min(gaps)) < 2.0 * scenario.robot.radius_m + 0.05:
        return None
    return builders


def _circle_route(
    scenario: Scenario,
    robot_poses: tuple[tuple[float, float, float], tuple[float, float, float]],
    pre: list[tuple[float, float]],
    approach: list[tuple[float, float]],
    headings: list[float],
    centre: tuple[float, float],
    radius: float,
) -> list[_Builder]:
    """Out to the transition circle, along it, and in (docs/physics.md §5.3)."""
    ctl = scenario.control
    px, py = centre
    r = scenario.robot.radius_m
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
        b.turn_to(math.atan2(out[1] - y0, out[0] - x0), ctl.turn_rate_rad_s)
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
        _arrive(b, pre[j], approach[j], headings[j], ctl)
    return builders


def _hull_route(
    scenario: Scenario,
    robot_poses: tuple[tuple[float, float, float], tuple[float, float, float]],
    pre: list[tuple[float, float]],
    approach: list[tuple[float, float]],
    headings: list[float],
    part_world: F64,
    margin_m: float | None = None,
) -> list[_Builder]:
    """Out to the part's convex hull grown by r + margin (the clearance margin unless `margin_m`), along that
    outline, and in.

    The tight version of the transition circle: it needs room for the robots only around the part's outline,
    not around its circumcircle, so corrections stay possible in doorways and bays. Directions are chosen as
    for the circle (apart if possible, else the second robot waits for the first).
    """
    ctl = scenario.control
    r = scenario.robot.radius_m
    gap = ctl.clearance_margin_m if margin_m is None else margin_m
    grown = orient(Polygon(part_world).convex_hull.buffer(r + gap, join_style="mitre", mitre_limit=2.0))
    ring = grown.exterior
    corners = np.asarray(ring.coords, dtype=np.float64)[:-1]
    at = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(np.asarray(ring.coords), axis=0).T))))[:-1]
    perimeter = float(ring.length)
    starts = [float(ring.project(Point(robot_poses[j][0], robot_poses[j][1]))) for j in range(2)]
    ends = [float(ring.project(Point(*pre[j]))) for j in range(2)]
    to_angle = 2.0 * math.pi / perimeter
    margin = (2.0 * r + 0.05) * to_angle
    best: tuple[float, tuple[int, int], bool] | None = None
    for t1 in (1, -1):
        for t2 in (1, -1):
            arcs = [
                _arc_interval(starts[0] * to_angle, ends[0] * to_angle, t1),
                _arc_interval(starts[1] * to_angle, ends[1] * to_angle, t2),
            ]
            length = max(arcs[0][1], arcs[1][1])
            clash = _intervals_overlap(arcs[0], arcs[1], margin)
            if best is None or (clash, length) < (best[2], best[0]):
                best = (length, (t1, t2), clash)
    assert best is not None
    turns, clash = best[1], best[2]

    def waypoints(s0: float, s1: float, turn: int) -> list[tuple[float, float]]:
        span = (s1 - s0) % perimeter if turn > 0 else (s0 - s1) % perimeter
        ahead = (at - s0) % perimeter if turn > 0 else (s0 - at) % perimeter
        order = np.argsort(ahead)
        pts = [tuple(corners[k]) for k in order if 1e-9 < ahead[k] < span - 1e-9]
        end = ring.interpolate(s1)
        return [(float(x), float(y)) for x, y in pts] + [(float(end.x), float(end.y))]

    def drive(b: _Builder, points: list[tuple[float, float]]) -> None:
        for x, y in points:
            if math.hypot(x - b.x, y - b.y) < 1e-6:
                continue
            b.turn_to(math.atan2(y - b.y, x - b.x), ctl.turn_rate_rad_s)
            b.line(x, y, ctl.transit_speed_m_s, ctl.transit_accel_m_s2)

    builders = []
    for j in range(2):
        x0, y0, psi0 = robot_poses[j]
        b = _Builder(x0, y0, psi0)
        out = ring.interpolate(starts[j])
        drive(b, [(float(out.x), float(out.y))])
        builders.append(b)
    loops = [waypoints(starts[j], ends[j], turns[j]) for j in range(2)]
    drive(builders[0], loops[0])
    if clash:
        builders[1].hold(max(0.0, builders[0].t - builders[1].t))
    drive(builders[1], loops[1])
    for j, b in enumerate(builders):
        drive(b, [pre[j]])
        b.turn_to(headings[j], ctl.turn_rate_rad_s)
        b.line(*approach[j], ctl.transit_speed_m_s, ctl.transit_accel_m_s2)
    return builders


def _route_trouble(
    scenario: Scenario,
    part: PartGeometry,
    sensed_part: tuple[float, float, float],
    builders: list[_Builder],
    robot_ids: tuple[str, str],
    checker: WorkspaceChecker | None,
    approach: list[tuple[float, float]],
    headings: list[float],
    push_len: list[float],
) -> str | None:
    """Why a route does not fit (robot disk too close to the sensed part, or to an obstacle), or None."""
    verts = transform_points(np.array([sensed_part]), part.vertices[None])
    r = scenario.robot.radius_m
    # The approach run ends δ_a from the part by construction; anything closer than half of it is a clash.
    limit = r + min(0.01, 0.5 * scenario.control.approach_gap_m)
    for j, b in enumerate(builders):
        pts = sample_path(b.segments) if b.segments else np.array([[b.x, b.y]])
        cp = closest_boundary_points(verts, pts[None])
        gap = np.where(cp.inside[0], -cp.distance[0], cp.distance[0])
        # A robot may end a primitive closer than the limit (its retreat is short and the part turned toward it):
        # the route may start there as long as it only moves away until it is clear.
        clear = np.flatnonzero(gap >= limit)
        lead = int(clear[0]) if clear.size else gap.size
        leaving = lead > 0 and bool(np.all(np.diff(gap[: lead + 1]) >= -1e-4)) and clear.size > 0
        checked = gap[lead:] if leaving else gap
        worst = (lead if leaving else 0) + int(np.argmin(checked))
        if gap[worst] < limit:
            return (
                f"{robot_ids[j]} passes {gap[worst] - r:+.3f} m from the part at ({pts[worst, 0]:.3f}, "
                f"{pts[worst, 1]:.3f}); it needs {limit - r:.3f} m"
            )
        if checker is None:
            continue
        # The robots' whole run must clear the obstacles: transition, push and retreat.
        run = np.array(
            [approach[j]]
            + [
                (
                    approach[j][0] + f * push_len[j] * math.cos(headings[j]),
                    approach[j][1] + f * push_len[j] * math.sin(headings[j]),
                )
                for f in np.linspace(0.0, 1.0, max(2, math.ceil(push_len[j] / 0.02)))
            ]
        )
        every = np.concatenate((pts, run), axis=0)
        free = checker.disks_free(every, r + scenario.control.obstacle_margin_m)
        if not np.all(free):
            k = int(np.argmin(free))
            return f"{robot_ids[j]} would touch an obstacle near ({every[k, 0]:.3f}, {every[k, 1]:.3f})"
    return None
