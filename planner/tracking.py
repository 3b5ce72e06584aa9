"""Tracking a planned path with robust primitives: the hybrid tracker of the paper's §V-D (docs/physics.md §5.2).

The path's legs are followed in order: a *rotate* leg turns the part in place to its target orientation, a
*translate* leg moves it along a straight edge at constant orientation. At every decision the sensed pose
selects one mode:
1. orient: the heading error exceeds θ_tol → a rotation primitive, d from the nominal two-disk kinematics;
2. lateral: the cross-track error exceeds its tolerance → the translation primitive pushing toward the path;
3. advance: the translation primitive along the leg.
Every candidate push distance is shrunk until the primitive's reachable-set box (corrected bounds for the
translations; for the rotations, when given, their Monte Carlo envelopes, see `planner.rotation_envelope`)
placed at the sensed pose keeps all its corners within E_p of the path, and the part's footprint (grown by the
robots' room) stays clear of obstacles at the box corners and along the way. When no mode has an admissible push,
the tracker says so (`Stuck`) rather than push blindly.

Pure: the decision is a function of the sensed pose and the tracker's position along the path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.se2 import Pose, compose, relative, rotate, wrap_angle
from messages.scenario import Scenario
from planner.bounds import Box, facing_edges, nominal_rotation, reachable_box
from planner.errors import BoundsError
from planner.path_planning import Leg, PartPath
from planner.primitives import PrimitiveGeometry, primitive_geometry
from planner.rotation_envelope import RotationEnvelope
from planner.workspace import Footprint, WorkspaceChecker


def box_corners(box: Box) -> F64:
    """The 8 corners `(8, 3)` of a pose box, as start-frame poses."""
    return box.corners()


def distance_to_polyline(points: F64, polyline: F64) -> F64:
    """`(N,)` distance of each point `(N, 2)` to a polyline `(M, 2)` [m]."""
    a = polyline[:-1][None]
    d = polyline[1:][None] - a
    rel = points[:, None, :] - a
    length2 = np.maximum(np.sum(d * d, axis=-1), 1e-300)
    t = np.clip(np.sum(rel * d, axis=-1) / length2, 0.0, 1.0)
    foot = a + t[..., None] * d
    return np.asarray(np.min(np.hypot(*(points[:, None, :] - foot).transpose(2, 0, 1)), axis=1))


@dataclass(frozen=True)
class Action:
    """One primitive to execute.

    Attributes:
        primitive: primitive name.
        distance_m: robot travel d [m].
        mode: `orient`, `lateral` or `advance`.
        leg: index of the path leg it serves.
        start: the sensed start pose it was planned from.
        box: its reachable-set box in the start frame.
        tube_m: the tube its box was kept in: E_p, or the wider recovery tube (`RECOVERY_TUBE`) when nothing
            fitted in E_p.
    """

    primitive: str
    distance_m: float
    mode: str
    leg: int
    start: Pose
    box: Box
    tube_m: float = math.inf

    def predicted_world_box(self) -> F64:
        """The box's 8 corners as world poses `(8, 3)`."""
        return np.array([compose(self.start, tuple(c)) for c in box_corners(self.box)])


Feasibility = Callable[[Action], str | None]
"""Vets a candidate action: None when it can be executed, else why not."""


@dataclass(frozen=True)
class Done:
    """The sensed pose is at the goal (within the stop share of the goal tolerance)."""

    error_m: float
    error_rad: float


@dataclass(frozen=True)
class Stuck:
    """No mode has an admissible push; `reason` says what blocked each."""

    reason: str


RECOVERY_TUBE = 1.5
"""When no push keeps its box within E_p of the path, the tube is widened by this factor for one decision.

A part that ends a turn off the path's line can be left where every box leaves the tube by a few millimetres
(1-12 mm in the stuck runs of `trials assembly_synth` and `t_shape_synth`, seed 0): stopping there gives up a
run that one short push would save. The tube keeps the part clear of obstacles only through the path's
clearance; every box is also checked against the obstacles themselves (`admissible`), so the wider tube keeps
that check and gives up only the margin. The loop reports every such push (`tube_widened`)."""


@dataclass
class PathTracker:
    """Follows a `PartPath` leg by leg; `decide` is called with each new sensed pose."""

    scenario: Scenario
    part: PartGeometry
    path: PartPath
    checker: WorkspaceChecker | None
    rotation_boxes: dict[str, RotationEnvelope] = field(default_factory=dict)
    legs: list[Leg] = field(init=False)
    leg: int = field(init=False, default=0)
    _prims: dict[str, PrimitiveGeometry] = field(init=False)
    _boxes: dict[tuple[str, float], Box | None] = field(init=False, default_factory=dict)
    _footprints: dict[str, Footprint] = field(init=False)
    _goal_pushes: int = field(init=False, default=0)
    _tube_scale: float = field(init=False, default=1.0)
    _polyline: F64 = field(init=False)

    def __post_init__(self) -> None:
        self.legs = self.path.legs()
        self._prims = {
            p.name: primitive_geometry(self.part, p, self.scenario.robot.radius_m) for p in self.scenario.primitives
        }
        # During a push the part and the primitive's two robots sweep the workspace, wherever else the robots
        # could stand: each primitive's footprint is the part and its robots' disks at their contacts (grown by
        # the robots' obstacle margin), not the part grown by a diameter all round, which a larger part or a
        # sharp corner (a triangle's 45°, mitred) could not take into a bay it fits.
        margin = self.scenario.control.obstacle_margin_m
        self._footprints = {
            name: _push_footprint(self.part, prim, self.scenario.robot.radius_m + margin)
            for name, prim in self._prims.items()
        }
        self._polyline = np.array([s[:2] for s in self.path.states])

    # ---- geometry of the path -----------------------------------------------------------------------------

    @property
    def goal(self) -> Pose:
        """The final path state."""
        return self.path.states[-1]

    def _box(self, name: str, d: float) -> Box | None:
        # Boxes are cached by (primitive, d to the millimetre): rotation boxes cost a kinematic sweep each.
        key = (name, round(d, 3))
        if key not in self._boxes:
            envelope = self.rotation_boxes.get(name)
            if envelope is not None:
                self._boxes[key] = envelope.box(key[1])
            else:
                try:
                    self._boxes[key] = reachable_box(self.scenario, self.part, self._prims[name], key[1])
                except BoundsError:
                    self._boxes[key] = None
        return self._boxes[key]

    def admissible(self, sensed: Pose, name: str, d: float) -> tuple[Box | None, str]:
        """The box of (primitive, d) at the sensed pose if it stays in the tube and clear; else why not."""
        box = self._box(name, d)
        if box is None:
            return None, f"{name}: no bound at d = {d:.3f} m"
        corners = np.array([compose(sensed, tuple(c)) for c in box_corners(box)])
        e_p = self._tube_m()
        off = distance_to_polyline(corners[:, :2], self._polyline)
        if float(np.max(off)) > e_p:
            return None, f"{name} d={d:.2f}: box leaves the E_p tube by {float(np.max(off)) - e_p:.3f} m"
        if self.checker is not None:
            centre = compose(sensed, box.centre())
            sweep = np.array(
                [
                    (
                        sensed[0] + f * (centre[0] - sensed[0]),
                        sensed[1] + f * (centre[1] - sensed[1]),
                        sensed[2] + f * (centre[2] - sensed[2]),
                    )
                    for f in np.linspace(0.0, 1.0, 6)
                ]
            )
            poses = np.concatenate((corners, sweep), axis=0)
            if not np.all(self.checker.footprint_free(self._footprints[name], poses)):
                return None, f"{name} d={d:.2f}: the part and its robots would touch an obstacle"
        return box, ""

    def _tube_m(self) -> float:
        """The tube the boxes must stay in: E_p, widened in a recovery decision."""
        task = self.scenario.task
        return task.E_p_m * self._tube_scale if task is not None else math.inf

    def _longest(self, sensed: Pose, name: str, d_max: float) -> tuple[float, Box | None, str]:
        """The longest admissible push ≤ d_max on the tracker's grid, with its box (or why none is)."""
        trk = self.scenario.tracking
        d = d_max
        why = ""
        while d >= trk.min_push_m - 1e-12:
            box, why = self.admissible(sensed, name, d)
            if box is not None:
                return d, box, ""
            d = (
                d - trk.push_step_m
                if d - trk.push_step_m >= trk.min_push_m
                else (d * 0.5 if d > trk.min_push_m else 0.0)
            )
        return 0.0, None, why

    def _translation_towards(self, sensed: Pose, direction: float) -> tuple[str, float]:
        """The translation primitive whose push points closest to the world `direction`, and the misalignment."""
        best, err = "", math.inf
        for name, prim in self._prims.items():
            if prim.kind != "translation":
                continue
            u = prim.push_direction
            heading = sensed[2] + math.atan2(u[1], u[0])
            off = abs(wrap_angle(heading - direction))
            if off < err:
                best, err = name, off
        return best, err

    def _rotation_for(self, delta: float) -> tuple[str, float]:
        """The rotation primitive turning by `delta` and the robot travel that does so nominally.

        The nominal turn is the two-disk kinematics where the pushed edges are parallel and facing, else the
        mean turn of the primitive's Monte Carlo envelope (a pivot, edges at an angle, one edge pushed twice).
        """
        for name, prim in self._prims.items():
            if prim.kind != "rotation" or self._turn_sign(name, prim) * delta <= 0:
                continue
            envelope = self.rotation_boxes.get(name)
            if envelope is not None and not facing_edges(prim):
                return name, envelope.distance_for_turn(delta)
            grid = np.linspace(0.0, prim.distance_m, 201)
            turn = np.abs(nominal_rotation(prim, self.scenario.robot.radius_m, grid))
            d = float(np.interp(min(abs(delta), float(turn[-1])), turn, grid))
            return name, d
        return "", 0.0

    def _turn_sign(self, name: str, prim: PrimitiveGeometry) -> float:
        """+1 for a primitive that turns the part CCW: its envelope's mean turn where it has one (a pivot's
        sense is not its robots' couple about the COM), else the sign of that couple."""
        envelope = self.rotation_boxes.get(name)
        if envelope is not None and not facing_edges(prim):
            return 1.0 if envelope.turn_rad(prim.distance_m) > 0.0 else -1.0
        return prim.rotation_sign

    # ---- decisions ------------------------------------------------------------------------------------------

    def decide(self, sensed: Pose, feasible: Feasibility | None = None) -> Action | Done | Stuck:
        """The next primitive for the sensed pose (or Done at the goal, or Stuck).

        Candidates are tried in the mode order orient → lateral → advance; `feasible`, when given, vets each
        (typically: can the robots reach its push start without touching anything?) and returns why not, so a
        correction the robots cannot get to gives way to the next mode instead of stopping the run. When
        nothing fits the tube, the decision is made once more in the wider recovery tube (`RECOVERY_TUBE`).
        """
        goal_pushes = self._goal_pushes
        decision = self._decide(sensed, feasible)
        if not isinstance(decision, Stuck) or "E_p tube" not in decision.reason:
            return decision
        self._goal_pushes = goal_pushes
        self._tube_scale = RECOVERY_TUBE
        try:
            recovery = self._decide(sensed, feasible)
        finally:
            self._tube_scale = 1.0
        if isinstance(recovery, Stuck):
            return Stuck(f"{decision.reason}; in the {RECOVERY_TUBE:g}x tube: {recovery.reason}")
        return recovery

    def _decide(self, sensed: Pose, feasible: Feasibility | None) -> Action | Done | Stuck:
        trk = self.scenario.tracking
        task = self.scenario.task
        tol_m = (task.goal_tolerance_m if task is not None else 0.05) * trk.stop_fraction
        tol_rad = (task.goal_tolerance_rad if task is not None else 0.1) * trk.stop_fraction
        reasons: list[str] = []
        while self.leg < len(self.legs):
            complete, candidates = self._serve(sensed, self.legs[self.leg], tol_m, tol_rad, reasons)
            action = self._first_feasible(candidates, feasible, reasons)
            if action is not None:
                return action
            if not complete:
                return Stuck("; ".join(reasons) or "no admissible primitive")
            self.leg += 1
        goal = self.goal
        err_m = math.hypot(sensed[0] - goal[0], sensed[1] - goal[1])
        err_rad = abs(wrap_angle(sensed[2] - goal[2]))
        if err_m <= tol_m and err_rad <= tol_rad:
            return Done(err_m, err_rad)
        if self._goal_pushes >= trk.goal_corrections and task is not None:
            # After that many corrections, the goal tolerance less the sensing error will do (never less than
            # the stop share): the true pose is then still within the tolerance.
            er = self.scenario.errors
            loose_m = max(tol_m, task.goal_tolerance_m - er.E_t_m)
            loose_rad = max(tol_rad, task.goal_tolerance_rad - er.E_theta_rad)
            if err_m <= loose_m and err_rad <= loose_rad:
                return Done(err_m, err_rad)
        self._goal_pushes += 1
        # At the end of the path but off the goal: one more corrective push toward it.
        action = self._first_feasible(self._correct_at_goal(sensed, tol_m, tol_rad, reasons), feasible, reasons)
        if action is not None:
            return action
        return Stuck("; ".join(reasons) or "no admissible primitive at the goal")

    @staticmethod
    def _first_feasible(candidates: list[Action], feasible: Feasibility | None, reasons: list[str]) -> Action | None:
        for action in candidates:
            why = feasible(action) if feasible is not None else None
            if why is None:
                return action
            reasons.append(f"{action.mode} {action.primitive}: {why}")
        return None

    def _serve(
        self, sensed: Pose, leg: Leg, tol_m: float, tol_rad: float, reasons: list[str]
    ) -> tuple[bool, list[Action]]:
        """Whether `leg` is complete, and the candidate actions that make progress on it, best first."""
        trk = self.scenario.tracking
        last = self.leg == len(self.legs) - 1
        if leg.kind == "rotate":
            need = wrap_angle(leg.end[2] - sensed[2])
            if abs(need) <= self._turn_tolerance(self.leg, tol_rad):
                return True, []
            # The turns drift the part (a rotation primitive moves the COM as it turns): once the turn would land
            # it more than half the tube across the next leg (`_landing_miss`), push it back before turning,
            # while a push still fits in the tube; else turn, and push back only when no turn fits.
            target = self._turn_start(sensed, need, leg.start)
            drift = math.inf if target is None else self._landing_miss(sensed, target)
            task = self.scenario.task
            e_p = task.E_p_m if task is not None else math.inf
            if target is not None and drift > 0.5 * e_p:
                back = self._recentre_to(sensed, target, reasons)
                if back is not None:
                    return False, [back]
            turn = self._orient(sensed, need, reasons)
            if turn is not None:
                return False, [turn]
            return False, [] if target is None else _some(self._recentre_to(sensed, target, reasons))
        ax, ay = leg.start[0], leg.start[1]
        bx, by = leg.end[0], leg.end[1]
        length = math.hypot(bx - ax, by - ay)
        tx, ty = (bx - ax) / length, (by - ay) / length
        along = (sensed[0] - ax) * tx + (sensed[1] - ay) * ty
        cross = -(sensed[0] - ax) * ty + (sensed[1] - ay) * tx
        remaining = length - along
        turn_start = self._next_turn_start(sensed, tol_rad)
        if turn_start is not None:
            # The turn that follows drifts the part (its box is not centred on the start): the leg ends where
            # that turn must start to land centred on the corner, so the advance itself leaves the room a push
            # back would otherwise have to make before the turn.
            remaining = (turn_start[0] - sensed[0]) * tx + (turn_start[1] - sensed[1]) * ty
        finish = tol_m if last else trk.lateral_tolerance_m
        candidates: list[Action] = []
        head_err = wrap_angle(leg.end[2] - sensed[2])
        if abs(head_err) > trk.heading_tolerance_rad:
            candidates += _some(self._orient(sensed, head_err, reasons))
        if abs(cross) > trk.lateral_tolerance_m or (last and remaining <= finish and abs(cross) > tol_m):
            toward = math.atan2(ty, tx) + (-0.5 * math.pi if cross > 0 else 0.5 * math.pi)
            candidates += _some(self._push(sensed, toward, abs(cross), "lateral", reasons))
        # Progress along the leg is done when it is within `finish` of its end, or past the leg's end when the
        # turn would rather start beyond it than the tube admits (a pivot's box lies well off its start): then
        # only the corrections above (if any) remain, and the turn's own push back (`_recentre_to`) takes over.
        advance = None if remaining <= finish else self._push(sensed, math.atan2(ty, tx), remaining, "advance", reasons)
        if advance is None and (remaining <= finish or (turn_start is not None and along >= length - finish)):
            return not candidates, candidates
        return False, [*candidates, *_some(advance)]

    def _orient(self, sensed: Pose, need: float, reasons: list[str]) -> Action | None:
        name, d = self._rotation_for(need)
        if not name:
            reasons.append(f"no rotation primitive turns {math.degrees(need):+.1f}°")
            return None
        d = min(max(d, self.scenario.tracking.min_push_m), self._prims[name].distance_m)
        got, box, why = self._longest(sensed, name, d)
        if box is None:
            reasons.append(f"orient: {why}")
            return None
        return Action(name, got, "orient", self.leg, sensed, box, self._tube_m())

    def _landing_miss(self, sensed: Pose, target: tuple[float, float]) -> float:
        """How far off the corner a turn from `sensed` lands, counting only what the next leg cannot absorb.

        Turned from `sensed` instead of `target`, the part lands `sensed - target` off the corner. When a
        translation leg follows, the part of that miss along it is covered by the leg's own advance (a turn
        landing short or long of the corner only changes how far the next push goes); only the part across it
        needs a push of its own.
        """
        dx, dy = sensed[0] - target[0], sensed[1] - target[1]
        following = self.leg + 1
        if following < len(self.legs) and self.legs[following].kind == "translate":
            nxt = self.legs[following]
            lx, ly = nxt.end[0] - nxt.start[0], nxt.end[1] - nxt.start[1]
            length = math.hypot(lx, ly)
            if length > 0.0:
                along = (dx * lx + dy * ly) / length
                if abs(along) < length:
                    return abs(-dx * ly + dy * lx) / length
        return math.hypot(dx, dy)

    def _turn_tolerance(self, index: int, tol_rad: float) -> float:
        """The heading error at which rotate leg `index` is done: θ_tol, or `tol_rad` (the goal's) on the last."""
        return tol_rad if index == len(self.legs) - 1 else self.scenario.tracking.heading_tolerance_rad

    def _next_turn_start(self, sensed: Pose, tol_rad: float) -> tuple[float, float] | None:
        """Where the turn after the current (translate) leg should start (`_turn_start`), or None when no turn
        follows it or the turn is already within its tolerance from here (`tol_rad`: the goal's, as `decide`
        passes it)."""
        following = self.leg + 1
        if following >= len(self.legs) or self.legs[following].kind != "rotate":
            return None
        turn = self.legs[following]
        need = wrap_angle(turn.end[2] - sensed[2])
        if abs(need) <= self._turn_tolerance(following, tol_rad):
            return None
        return self._turn_start(sensed, need, turn.start)

    def _turn_start(self, sensed: Pose, need: float, corner: Pose) -> tuple[float, float] | None:
        """Where the part should start the turn it needs so that the turn's box is centred on `corner` (None
        without a rotation primitive or a box for it)."""
        name, d = self._rotation_for(need)
        if not name:
            return None
        d = min(max(d, self.scenario.tracking.min_push_m), self._prims[name].distance_m)
        box = self._box(name, round(d, 3))
        if box is None:
            return None
        cx, cy, _ = box.centre()
        dx, dy = rotate(sensed[2], cx, cy)
        return corner[0] - dx, corner[1] - dy

    def _recentre_to(self, sensed: Pose, target: tuple[float, float], reasons: list[str]) -> Action | None:
        """A push that puts the part at `target`, where the turn it needs lands centred on the path's corner
        (`_turn_start`).

        A rotation primitive moves the COM as it turns (its box is not centred on the start): when the turn's
        box leaves the tube from the sensed pose, the part is first moved by the opposite of the box centre's
        offset, so that the turn's predicted outcome is centred on the corner, where the tube is widest.
        """
        dx, dy = target[0] - sensed[0], target[1] - sensed[1]
        dist = math.hypot(dx, dy)
        if dist < self.scenario.tracking.lateral_tolerance_m:
            reasons.append(f"recentre: the turn's box leaves the tube even from the corner ({dist:.3f} m off it)")
            return None
        return self._push(sensed, math.atan2(dy, dx), dist, "recentre", reasons, project=True)

    def _push(
        self, sensed: Pose, direction: float, wanted: float, mode: str, reasons: list[str], *, project: bool = False
    ) -> Action | None:
        """The translation closest to `direction`, pushed to cover `wanted` along it, or (`project`) only its
        component along the primitive's axis (the rest is left to a later push along the other axis)."""
        name, misalign = self._translation_towards(sensed, direction)
        # A part with few directions (a triangle's three) may have none within 30° of a correction it needs: a
        # push up to 50° off still corrects it (the along-leg error it adds, the next advance takes up), and a
        # projected push, whose remainder the next push takes, up to 70°. With Table I's four axes, no correction
        # is ever more than 45° off one of them.
        limit = 70.0 if project else (30.0 if mode == "advance" else 50.0)
        if misalign > math.radians(limit) + 1e-9:
            reasons.append(f"{mode}: no translation primitive points within {limit:.0f}° of the path")
            return None
        reach = wanted * math.cos(misalign) if project else wanted / max(math.cos(misalign), 1e-3)
        d_max = min(reach, self._prims[name].distance_m)
        got, box, why = self._longest(sensed, name, max(d_max, self.scenario.tracking.min_push_m))
        if box is None:
            reasons.append(f"{mode}: {why}")
            return None
        return Action(name, got, mode, self.leg, sensed, box, self._tube_m())

    def _correct_at_goal(self, sensed: Pose, tol_m: float, tol_rad: float, reasons: list[str]) -> list[Action]:
        goal = self.goal
        candidates: list[Action] = []
        need = wrap_angle(goal[2] - sensed[2])
        if abs(need) > tol_rad:
            candidates += _some(self._orient(sensed, need, reasons))
        dx, dy = goal[0] - sensed[0], goal[1] - sensed[1]
        dist = math.hypot(dx, dy)
        if dist > tol_m:
            # Any direction is reachable from the part's directions (they span the plane): push along the one
            # closest to the goal.
            candidates += _some(self._push(sensed, math.atan2(dy, dx), dist, "advance", reasons, project=True))
        return candidates


def _push_footprint(part: PartGeometry, prim: PrimitiveGeometry, disk_m: float) -> Footprint:
    """The part and the primitive's two robot disks (radius `disk_m`) at their start, as one body-frame outline."""
    shape = shapely.union_all([Polygon(part.vertices), *(Point(*c).buffer(disk_m) for c in prim.start_centres)])
    if shape.geom_type != "Polygon":
        shape = shape.convex_hull
    coords = np.asarray(shape.exterior.coords, dtype=np.float64)[:-1]
    return Footprint(vertices=coords, radius_m=float(np.max(np.hypot(coords[:, 0], coords[:, 1]))))


def _some(action: Action | None) -> list[Action]:
    return [] if action is None else [action]


def violates(action: Action, sensed_after: Pose, scenario: Scenario) -> bool:
    """Whether the sensed outcome lies outside the predicted box grown by the sensing error (E_t, E_θ)."""
    b = action.box
    rel = b.in_frame(np.array([relative(action.start, sensed_after)]))[0]
    e_t, e_th = scenario.errors.E_t_m, scenario.errors.E_theta_rad
    return not (
        b.x[0] - e_t <= rel[0] <= b.x[1] + e_t
        and b.y[0] - e_t <= rel[1] <= b.y[1] + e_t
        and b.theta[0] - e_th <= rel[2] <= b.theta[1] + e_th
    )
