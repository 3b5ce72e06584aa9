"""A collision-free path for the part through the workspace (paper §IV-D, §V-E), with OMPL.

The part can only translate along one of its body axes (the four translation primitives) or turn (the two
rotation primitives), so the motion between two path states a → b is checked, and later executed, as
*rotate – translate – rotate*: turn at a to the edge orientation θ_e (the orientation, among the four that put a
body axis along the edge, closest to both a's and b's), translate to b at θ_e, turn to b's orientation. The
planner sees exactly that motion through a Python motion validator that checks the whole edge at once.

Validity: the part's footprint grown by the room the robots need to push it (their diameter 2r, plus the
tracking tube E_p, plus a margin) must stay inside the workspace and clear of every obstacle.

OMPL objects live only inside `plan_path`: states are copied out as floats, nothing of OMPL outlives the call.
OMPL's logging is off unless asked for. RRTConnect stops at its first solution, so a seed reproduces the path;
PRM grows its roadmap in a thread and is not bit-reproducible (docs/libraries.md).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from geometry.linalg import F64, sum_in_order
from geometry.part import PartGeometry
from geometry.se2 import Pose, wrap_angle
from messages.scenario import Scenario
from planner.errors import PathPlanningError
from planner.primitives import PrimitiveGeometry, primitive_geometry
from planner.workspace import Footprint, WorkspaceChecker, angle_steps


class PlannerName(StrEnum):
    """The sampling-based planners on offer."""

    RRTCONNECT = "rrtconnect"
    PRM = "prm"


BODY_AXES: tuple[float, ...] = tuple(k * 0.5 * math.pi for k in range(4))
"""The translation directions of Table I's primitives (`x+ y+ x- y-`), as body-frame angles [rad]."""


MOTION_CHECKS_PER_S = 2000.0
"""Motion checks per second of `planning.time_limit_s`: what the reference host (2 cores, idle) checks."""


def translation_axes(scenario: Scenario) -> tuple[float, ...]:
    """The body-frame directions [rad, in [0, 2π)] the scenario's translation primitives push the part along.

    A part may translate along any set of directions its edges allow (`planner.synthesis.part_motions`): the
    planner gives each leg an orientation that puts one of them along the leg. Directions within 1e-9 rad of
    a body axis are that axis exactly. Without translation primitives, the body axes.
    """
    found: list[float] = []
    for spec in scenario.primitives:
        if spec.kind != "translation":
            continue
        prim = primitive_geometry(PartGeometry.from_spec(scenario.part), spec, scenario.robot.radius_m)
        angle = math.atan2(float(prim.push_direction[1]), float(prim.push_direction[0])) % (2.0 * math.pi)
        axis = min(BODY_AXES, key=lambda b: abs(wrap_angle(angle - b)))
        angle = axis if abs(wrap_angle(angle - axis)) < 1e-9 else angle
        if all(abs(wrap_angle(angle - a)) > 1e-9 for a in found):
            found.append(angle)
    return tuple(sorted(found)) or BODY_AXES


def edge_orientation(a: Pose, b: Pose, axes: tuple[float, ...] = BODY_AXES) -> float:
    """The orientation for translating a → b: a translation direction along the edge, closest to both ends'
    orientations."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    if math.hypot(dx, dy) < 1e-9:
        return a[2]
    psi = math.atan2(dy, dx)
    options = [psi - axis for axis in axes]
    return min(options, key=lambda t: (abs(wrap_angle(a[2] - t)) + abs(wrap_angle(b[2] - t)), wrap_angle(t)))


def motion_poses(a: Pose, b: Pose, radius_m: float, step_m: float, axes: tuple[float, ...] = BODY_AXES) -> F64:
    """Poses `(N, 3)` along the rotate–translate–rotate motion a → b, spaced so no footprint point of
    circumradius `radius_m` moves more than `step_m` between them."""
    te = edge_orientation(a, b, axes)
    out = []
    for start, end, at in ((a[2], te, a), (te, b[2], b)):
        span = wrap_angle(end - start)
        n = angle_steps(span, radius_m, step_m)
        for k in range(n + 1):
            out.append((at[0], at[1], start + span * k / n))
        if at is a:
            length = math.hypot(b[0] - a[0], b[1] - a[1])
            m = max(1, math.ceil(length / step_m))
            for k in range(1, m):
                f = k / m
                out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), te))
    return np.array(out)


@dataclass(frozen=True)
class Leg:
    """One piece of the executable path: a turn in place or a translation at constant orientation.

    Attributes:
        kind: `rotate` or `translate`.
        start: pose at the start of the leg.
        end: pose at its end (same position for a turn, same orientation for a translation).
    """

    kind: str
    start: Pose
    end: Pose


@dataclass(frozen=True)
class PartPath:
    """A planned path.

    Attributes:
        states: the path vertices (x [m], y [m], θ [rad]) from start to goal.
        planner: the planner that found it.
        planning_time_s: wall time of planning and simplification [s] (a measurement, not used by the core).
        room: `corrections` when the robots can circle the part anywhere along the path (up to the staging
            pose), `tight` when the path only has room for pushing (`PlanningSpec.correction_room`).
        axes: the translation directions the legs are travelled along (`translation_axes`).
    """

    states: tuple[Pose, ...]
    planner: str
    planning_time_s: float
    room: str = "tight"
    axes: tuple[float, ...] = BODY_AXES

    def legs(self) -> list[Leg]:
        """The rotate / translate legs the tracker follows, in order (zero-length legs dropped)."""
        legs: list[Leg] = []
        for a, b in zip(self.states, self.states[1:], strict=False):
            te = edge_orientation(a, b, self.axes)
            pa = (a[0], a[1], te)
            pb = (b[0], b[1], te)
            if abs(wrap_angle(te - a[2])) > 1e-9:
                legs.append(Leg("rotate", a, pa))
            if math.hypot(b[0] - a[0], b[1] - a[1]) > 1e-9:
                legs.append(Leg("translate", pa, pb))
            if abs(wrap_angle(b[2] - te)) > 1e-9:
                legs.append(Leg("rotate", pb, b))
        return legs

    def length_m(self) -> float:
        """Length of the positional path [m]."""
        return sum_in_order(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(self.states))


def planning_footprint(scenario: Scenario, part: PartGeometry) -> Footprint:
    """The part grown by the robots' diameter, the tracking tube E_p and the planner margin."""
    task = scenario.task
    e_p = task.E_p_m if task is not None else 0.0
    return Footprint.grown(part.vertices, 2.0 * scenario.robot.radius_m + e_p + scenario.planning.margin_m)


def correction_footprint(scenario: Scenario, part: PartGeometry) -> Footprint:
    """Room for corrections: the part's convex hull grown by what the robots sweep going around it between
    primitives (`executor.sequencer`'s "around" route and the approach poses), the tube E_p and the planner
    margin. The hull, not the part, because the robots go around the L's inner corner."""
    task = scenario.task
    e_p = task.E_p_m if task is not None else 0.0
    ctl = scenario.control
    # A robot's disk reaches 2r + this beyond the part's outline: on the "around" route (clearance margin) or
    # at its approach pose (approach gap). The lead-in before the approach pose is shortened where it lacks room.
    reach = max(ctl.clearance_margin_m, ctl.approach_gap_m)
    grow = 2.0 * scenario.robot.radius_m + reach + e_p + scenario.planning.margin_m
    hull = np.asarray(Polygon(part.vertices).convex_hull.exterior.coords, dtype=np.float64)[:-1]
    # Joined with the tight footprint, whose mitred corners can reach beyond the grown hull: every path valid
    # for this footprint is valid for the tight one.
    union = Polygon(Footprint.grown(hull, grow).vertices).union(Polygon(planning_footprint(scenario, part).vertices))
    coords = np.asarray(union.exterior.coords, dtype=np.float64)[:-1]
    return Footprint(vertices=coords, radius_m=float(np.max(np.hypot(coords[:, 0], coords[:, 1]))))


def approach_footprint(scenario: Scenario, part: PartGeometry) -> Footprint | None:
    """What the final straight approach into the goal sweeps: the part and the two robots pushing it in.

    The robots need the room to change sides of the part (`planning_footprint`) only where they change sides.
    Along the final approach they stay behind the part, on the translation that pushes it along the approach
    heading: the part's outline and each robot's disk over its approach gap, push and retreat, all
    grown by the tube E_p and the planner margin. None without an approach, or when no translation of the part
    points within 30° of the approach heading (the full footprint then applies).
    """
    task = scenario.task
    if task is None or task.approach_heading_rad is None:
        return None
    body_heading = task.approach_heading_rad - task.goal[2]
    best: tuple[float, PrimitiveGeometry] | None = None
    for spec in scenario.primitives:
        if spec.kind != "translation":
            continue
        prim = primitive_geometry(part, spec, scenario.robot.radius_m)
        off = abs(wrap_angle(math.atan2(float(prim.push_direction[1]), float(prim.push_direction[0])) - body_heading))
        if best is None or off < best[0]:
            best = (off, prim)
    if best is None or best[0] > math.radians(30.0):
        return None
    prim = best[1]
    ctl = scenario.control
    # The lead-in before the approach pose is not counted: the sequencer shortens it where it has no room.
    behind = ctl.approach_gap_m + ctl.retreat_m
    robots = [
        LineString([tuple(c), tuple(c - behind * u)]).buffer(scenario.robot.radius_m)
        for c, u in zip(prim.start_centres, prim.headings, strict=True)
    ]
    swept = shapely.union_all([Polygon(part.vertices), *robots])
    grown = swept.buffer(task.E_p_m + scenario.planning.margin_m, join_style="mitre", mitre_limit=2.0)
    if grown.geom_type != "Polygon":
        grown = grown.convex_hull
    coords = np.asarray(grown.exterior.coords, dtype=np.float64)[:-1]
    return Footprint(vertices=coords, radius_m=float(np.max(np.hypot(coords[:, 0], coords[:, 1]))))


def aligned_orientation(theta: float, a: Pose, b: Pose, axes: tuple[float, ...] = BODY_AXES) -> float:
    """Of the orientations with a translation direction along a → b, the one closest to `theta`."""
    psi = math.atan2(b[1] - a[1], b[0] - a[0])
    return wrap_angle(min((psi - axis for axis in axes), key=lambda t: (abs(wrap_angle(t - theta)), wrap_angle(t))))


EdgeCheck = Callable[[Pose, Pose], bool]


def _assign_orientations(
    pts: list[Pose], original: dict[int, float], edge_ok: EdgeCheck, axes: tuple[float, ...]
) -> list[Pose] | None:
    """Give each intermediate vertex the orientation its incoming edge is travelled in (≤ 45° turns), falling
    back to the planner's own orientation where that motion is blocked; None when neither fits somewhere."""
    out = [pts[0]]
    for k in range(1, len(pts)):
        prev = out[-1]
        if k == len(pts) - 1:
            nxt = pts[k]
            if not edge_ok(prev, nxt):
                return None
            out.append(nxt)
            break
        options = [aligned_orientation(prev[2], prev, pts[k], axes)]
        if k in original:
            options.append(original[k])
        for theta in options:
            candidate = (pts[k][0], pts[k][1], theta)
            if edge_ok(prev, candidate):
                out.append(candidate)
                break
        else:
            return None
    return out


def rotation_cost(states: tuple[Pose, ...], axes: tuple[float, ...] = BODY_AXES) -> float:
    """Total turning of the rotate–translate–rotate execution [rad]."""
    total = 0.0
    for a, b in itertools.pairwise(states):
        te = edge_orientation(a, b, axes)
        total += abs(wrap_angle(te - a[2])) + abs(wrap_angle(b[2] - te))
    return total


def _staircase(a: Pose, b: Pose, axes: tuple[float, ...]) -> list[Pose]:
    """The corners that join a → b by two translations along two of the part's directions, at a's orientation.

    For each two neighbouring directions (by angle) whose cone holds b − a: the corner after the first and the
    corner after the second push. With the body axes that is one corner along each axis.
    """
    dx, dy = b[0] - a[0], b[1] - a[1]
    world = [a[2] + axis for axis in axes]
    out: list[Pose] = []
    for i, first in enumerate(world):
        second = world[(i + 1) % len(world)]
        u = (math.cos(first), math.sin(first))
        v = (math.cos(second), math.sin(second))
        det = u[0] * v[1] - u[1] * v[0]
        if det < 1e-6:  # not a cone of less than 180°
            continue
        along_u = (dx * v[1] - dy * v[0]) / det
        along_v = (u[0] * dy - u[1] * dx) / det
        if along_u < -1e-9 or along_v < -1e-9:
            continue
        out.append((a[0] + along_u * u[0], a[1] + along_u * u[1], a[2]))
        out.append((a[0] + along_v * v[0], a[1] + along_v * v[1], a[2]))
        break
    return out


def smooth_orientations(
    states: tuple[Pose, ...],
    checker: WorkspaceChecker,
    footprint: Footprint,
    step_m: float,
    axes: tuple[float, ...] = BODY_AXES,
) -> tuple[Pose, ...]:
    """Fewer and smaller turns, a turn being a rotation primitive and its transitions. Intermediate vertices
    take the orientation of their incoming edge (the aligned orientation closest to the one before, so each
    turn is at most 45°); vertices whose removal keeps the path clear are dropped; an edge that needs a turn is
    replaced by two translations along the part's current body axes where that is clear and cheaper (length +
    1 m per radian of turning). Every motion of the result is checked; the planner's path is kept if it is not
    better."""
    cache: dict[tuple[Pose, Pose], bool] = {}

    def edge_ok(a: Pose, b: Pose) -> bool:
        # Trials share most of their edges: each motion is checked once.
        if (a, b) not in cache:
            cache[(a, b)] = check_path(checker, footprint, (a, b), step_m, axes)
        return cache[(a, b)]

    original = {k: st[2] for k, st in enumerate(states)}
    best = _assign_orientations(list(states), original, edge_ok, axes)
    if best is None:
        return states
    changed = True
    while changed:
        changed = False
        for k in range(1, len(best) - 1):
            assigned = _assign_orientations(best[:k] + best[k + 1 :], {}, edge_ok, axes)
            # A removal may not raise the cost and a corner must lower it by 1 µm or more, so the passes end.
            if assigned is not None and _cost(tuple(assigned), axes) <= _cost(tuple(best), axes) + 1e-9:
                best, changed = assigned, True
                break
        if changed:
            continue
        for k in range(len(best) - 1):
            a, b = best[k], best[k + 1]
            if abs(wrap_angle(edge_orientation(a, b, axes) - a[2])) < math.radians(1.0):
                continue
            for corner in _staircase(a, b, axes):
                trial = _assign_orientations([*best[: k + 1], corner, *best[k + 1 :]], {}, edge_ok, axes)
                if trial is not None and _cost(tuple(trial), axes) < _cost(tuple(best), axes) - 1e-6:
                    best, changed = trial, True
                    break
            if changed:
                break
    result = tuple(best)
    if not check_path(checker, footprint, result, step_m, axes):
        return states
    return result if _cost(result, axes) <= _cost(states, axes) + 1e-9 else states


def check_path(
    checker: WorkspaceChecker,
    footprint: Footprint,
    states: tuple[Pose, ...],
    step_m: float,
    axes: tuple[float, ...] = BODY_AXES,
) -> bool:
    """Whether every motion of the path keeps the footprint clear."""
    for a, b in itertools.pairwise(states):
        if not np.all(checker.footprint_free(footprint, motion_poses(a, b, footprint.radius_m, step_m, axes))):
            return False
    return True


def _cost(states: tuple[Pose, ...], axes: tuple[float, ...]) -> float:
    length = sum_in_order(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(states))
    return length + rotation_cost(states, axes)


def plan_path(
    scenario: Scenario,
    seed: int,
    start: Pose | None = None,
    goal: Pose | None = None,
    planner: PlannerName | None = None,
    time_limit_s: float | None = None,
    verbose: bool = False,
) -> PartPath:
    """A collision-free path from start to goal (the scenario's task unless given).

    Raises:
        PathPlanningError: no task or workspace, start or goal invalid, or no exact solution within the time
            limit; the message says which.
    """
    if scenario.workspace is None:
        msg = f"scenario {scenario.name!r} has no [workspace] to plan in"
        raise PathPlanningError(msg)
    task = scenario.task
    if task is None and (start is None or goal is None):
        msg = f"scenario {scenario.name!r} has no [task] (start, goal, E_p)"
        raise PathPlanningError(msg)
    s0 = start if start is not None else task.start  # type: ignore[union-attr]
    final = goal if goal is not None else task.goal  # type: ignore[union-attr]
    # With a final approach, plan to its staging pose in the open, then push straight into the goal.
    g0 = final if goal is not None or task is None else task.staging
    settings = scenario.planning
    name = PlannerName(planner or settings.planner)
    limit = time_limit_s if time_limit_s is not None else settings.time_limit_s
    part = PartGeometry.from_spec(scenario.part)
    step = settings.check_step_m
    # Motions are checked at poses where no footprint point has moved more than `step` since the last one: with
    # the obstacles grown by half of it, the sampled checks cover the whole swept region.
    checker = WorkspaceChecker(scenario.workspace, inflate_m=0.5 * step)
    footprint = planning_footprint(scenario, part)
    axes = translation_axes(scenario)
    # Into the goal the robots push from behind: the goal and the final approach need only what they sweep.
    final_footprint = (approach_footprint(scenario, part) if g0 != final else None) or footprint
    xmin, ymin, xmax, ymax = scenario.workspace.bounds_m
    poses = (("start", s0, footprint), ("goal", final, final_footprint), ("staging pose", g0, footprint))
    for label, pose, fp in poses:
        if not (xmin <= pose[0] <= xmax and ymin <= pose[1] <= ymax):
            msg = (
                f"the {label} ({pose[0]:.3f}, {pose[1]:.3f}) is outside the workspace [{xmin}, {ymin}, {xmax}, {ymax}]"
            )
            raise PathPlanningError(msg)
        if not checker.footprint_free(fp, np.array([pose]))[0]:
            room = (
                "with the robots pushing it from behind"
                if fp is not footprint
                else "grown by the robots' room to go around it"
            )
            msg = (
                f"the {label} pose ({pose[0]:.3f}, {pose[1]:.3f}, {math.degrees(pose[2]):.1f}°) puts the part, "
                f"{room} ({fp.radius_m:.2f} m circumradius), in collision with an obstacle or wall"
            )
            raise PathPlanningError(msg)
    started = time.perf_counter()
    if g0 != final and not check_path(checker, final_footprint, (g0, final), step, axes):
        msg = "the final straight approach from the staging pose into the goal is blocked"
        raise PathPlanningError(msg)
    # Every turn is a rotation primitive and its transitions: of a few plans (each seeded from `seed`), keep the
    # one with the least length + turning (1 m per radian). Plans with room for corrections come first.
    candidates = [("tight", footprint)]
    if settings.correction_room:
        roomy = correction_footprint(scenario, part)
        if bool(np.all(checker.footprint_free(roomy, np.array([s0, g0])))):
            candidates.insert(0, ("corrections", roomy))
    best: tuple[Pose, ...] | None = None
    room = ""
    failures = []
    for label, fp in candidates:
        for attempt in range(settings.attempts):
            try:
                found = _solve(name, seed * 1000 + attempt, s0, g0, limit, checker, fp, step, scenario, axes, verbose)
            except PathPlanningError as err:
                failures.append(str(err))
                continue
            found = smooth_orientations(found, checker, fp, step, axes)
            if best is None or _cost(found, axes) < _cost(best, axes):
                best, room = found, label
        if best is not None:
            break
    if best is None:
        raise PathPlanningError(failures[0])
    states = best
    if g0 != final:
        states = (*states, final)
    elapsed = time.perf_counter() - started
    # The simplifier uses the same checks; belt and braces.
    planned = states[:-1] if g0 != final else states
    if not check_path(checker, footprint, planned, step, axes) or not check_path(
        checker, final_footprint, states[len(planned) - 1 :], step, axes
    ):
        msg = "the simplified path failed its own collision check"
        raise PathPlanningError(msg)
    return PartPath(states=states, planner=name.value, planning_time_s=elapsed, room=room, axes=axes)


def _solve(
    name: PlannerName,
    seed: int,
    start: Pose,
    goal: Pose,
    limit: float,
    checker: WorkspaceChecker,
    footprint: Footprint,
    step: float,
    scenario: Scenario,
    axes: tuple[float, ...],
    verbose: bool,
) -> tuple[Pose, ...]:
    """Run OMPL; every OMPL object is local to this function."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_INFO if verbose else ou.LOG_NONE)
    ou.RNG.setSeed(max(1, int(seed) + 1))  # OMPL rejects 0
    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    xmin, ymin, xmax, ymax = scenario.workspace.bounds_m  # type: ignore[union-attr]
    bounds.setLow(0, xmin)
    bounds.setLow(1, ymin)
    bounds.setHigh(0, xmax)
    bounds.setHigh(1, ymax)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def valid(state: object) -> bool:
        pose = np.array([[state.getX(), state.getY(), state.getYaw()]])  # type: ignore[attr-defined]
        return bool(checker.footprint_free(footprint, pose)[0])

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()

    class EdgeValidator(ob.MotionValidator):  # type: ignore[misc]
        """The whole rotate–translate–rotate motion, checked in one batch."""

        def checkMotion(self, s1: object, s2: object, *_: object) -> bool:  # noqa: N802  (OMPL's name)
            checks[0] += 1
            a = (s1.getX(), s1.getY(), s1.getYaw())  # type: ignore[attr-defined]
            b = (s2.getX(), s2.getY(), s2.getYaw())  # type: ignore[attr-defined]
            return bool(np.all(checker.footprint_free(footprint, motion_poses(a, b, footprint.radius_m, step, axes))))

    validator = EdgeValidator(si)
    si.setMotionValidator(validator)
    s = space.allocState()
    g = space.allocState()
    for st, pose in ((s, start), (g, goal)):
        st.setX(pose[0])
        st.setY(pose[1])
        st.setYaw(wrap_angle(pose[2]))
    ss.setStartAndGoalStates(s, g)
    ss.setPlanner(og.RRTConnect(si) if name is PlannerName.RRTCONNECT else og.PRM(si))
    # The planner stops after a number of motion checks, not after a time: RRTConnect with a fixed seed then
    # finds the same path on a busy host as on an idle one (with a 10 s limit, a 2-core host at load 12 checked
    # 900 motions a second against 2000 idle, and the triangle's plan failed there). The time limit, 10 times
    # over, only stops a host far slower than that.
    budget = max(1, round(limit * MOTION_CHECKS_PER_S))
    checks = [0]
    by_count = ob.PlannerTerminationCondition(lambda: checks[0] >= budget)
    by_time = ob.timedPlannerTerminationCondition(10.0 * limit)
    stop = ob.plannerOrTerminationCondition(by_count, by_time)
    ss.solve(stop)
    if not ss.haveExactSolutionPath():
        msg = (
            f"{name.value} found no collision-free path in {checks[0]} motion checks ({limit:g} s of planning on "
            "the reference host; the goal may be unreachable)"
        )
        raise PathPlanningError(msg)

    def copied(path: og.PathGeometric) -> tuple[Pose, ...]:
        return tuple(
            (float(path.getState(i).getX()), float(path.getState(i).getY()), float(path.getState(i).getYaw()))
            for i in range(path.getStateCount())
        )

    raw = copied(ss.getSolutionPath())
    ss.simplifySolution()
    states = copied(ss.getSolutionPath())
    # OMPL's simplifier can return a path that "may slightly touch on an invalid region" (its own warning) when
    # its repair step fails; the planner's path, whose every motion the validator accepted, is then kept.
    if not check_path(checker, footprint, states, step, axes):
        states = raw
    # The goal's orientation as asked (OMPL wraps yaw to (−π, π]).
    states = (*states[:-1], (states[-1][0], states[-1][1], goal[2]))
    del ss, validator, si, space, stop, by_count, by_time
    return states
