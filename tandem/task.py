"""The whole assembly task in lockstep simulation: plan a path, then sense → choose a primitive → execute, again.

One run: the part starts at the task's start pose, the robots parked beside it; the path is planned once (OMPL);
the hybrid tracker picks each primitive from the freshly sensed pose; the sequencer plans both robots'
schedules around the part and the obstacles; the lockstep loop executes them. Every tick checks the true part
and robot disks against the obstacles. A run succeeds when the tracker reaches the goal, the true final pose is
within the goal tolerance and nothing touched an obstacle.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from executor.sequencer import PlanningError, PrimitivePlan, plan_primitive
from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.se2 import Pose, wrap_angle
from geometry.units import NS
from messages.scenario import Scenario
from planner.path_planning import PartPath, plan_path
from planner.primitives import scenario_primitive
from planner.rotation_envelope import RotationEnvelope, rotation_envelope
from planner.tracking import Action, Done, PathTracker, Stuck, violates
from planner.workspace import Footprint, WorkspaceChecker
from sim_backend.tracker import SimTracker
from sim_backend.world import SimWorld
from tandem.lockstep import BODIES, ROBOTS, Lockstep


@dataclass(frozen=True)
class PrimitiveRecord:
    """One executed primitive: what was chosen, from where, what it predicted and what happened."""

    primitive: str
    distance_m: float
    mode: str
    start: tuple[float, float, float]
    sensed_after: tuple[float, float, float]
    violation: bool

    def to_json(self) -> dict[str, Any]:
        """JSON record (angles in degrees)."""
        return {
            "primitive": self.primitive,
            "distance": self.distance_m,
            "mode": self.mode,
            "start": [self.start[0], self.start[1], math.degrees(self.start[2])],
            "sensed_after": [self.sensed_after[0], self.sensed_after[1], math.degrees(self.sensed_after[2])],
            "model_violation": self.violation,
        }


@dataclass(frozen=True)
class RunResult:
    """One run of the task.

    Attributes:
        run: run index.
        success: goal reached within tolerance with no obstacle contact.
        outcome: `goal`, `missed_goal` (tracker done but the true pose is off), `stuck: …`, `primitive_limit`.
        final_error_m, final_error_deg: true final pose against the goal.
        obstacle_contact: the part or a robot touched an obstacle or wall at some tick.
        primitives: the executed primitives.
        model_violations: primitives whose sensed outcome left their predicted box (grown by the sensing error).
        sim_time_s: simulated time.
        events: counted events of the control stack.
        trajectory: `(K, 3)` true part poses at every control tick.
    """

    run: int
    success: bool
    outcome: str
    final_error_m: float
    final_error_deg: float
    obstacle_contact: bool
    primitives: tuple[PrimitiveRecord, ...]
    model_violations: int
    sim_time_s: float
    events: dict[str, int]
    trajectory: F64 = field(repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        """JSON record."""
        return {
            "run": self.run,
            "success": self.success,
            "outcome": self.outcome,
            "final_error_m": self.final_error_m,
            "final_error_deg": self.final_error_deg,
            "obstacle_contact": self.obstacle_contact,
            "primitives": [p.to_json() for p in self.primitives],
            "model_violations": self.model_violations,
            "sim_time_s": self.sim_time_s,
            "events": self.events,
        }


def park_robots(
    scenario: Scenario,
    part: PartGeometry,
    pose: tuple[float, float, float],
    checker: WorkspaceChecker,
    rng: np.random.Generator,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Two robot poses on the transition circle around the part, clear of obstacles and of each other."""
    r = scenario.robot.radius_m
    radius = part.circumradius_m + r + scenario.control.clearance_margin_m
    angles = np.linspace(-math.pi, math.pi, 72, endpoint=False)
    centres = np.stack((pose[0] + radius * np.cos(angles), pose[1] + radius * np.sin(angles)), axis=-1)
    free = np.flatnonzero(checker.disks_free(centres, r + 0.05))
    if free.size < 2:
        msg = "no room to park the robots beside the part at its start"
        raise PlanningError(msg)
    first = int(rng.choice(free))
    sep = np.abs(np.angle(np.exp(1j * (angles[free] - angles[first]))))
    second = int(free[np.argmax(sep)])
    out = [(float(centres[k, 0]), float(centres[k, 1]), float(angles[k] + math.pi)) for k in (first, second)]
    return out[0], out[1]


@dataclass(frozen=True)
class TaskModel:
    """What every run of a task shares: the planned path and the rotation primitives' reachable sets.

    Attributes:
        path: the OMPL path (planned once; each run re-decides its primitives from what it senses).
        envelopes: Monte Carlo envelopes of the rotation primitives, by name.
    """

    path: PartPath
    envelopes: dict[str, RotationEnvelope]


def prepare_task(scenario: Scenario, seed: int, progress: Callable[[str, int, int], None] | None = None) -> TaskModel:
    """Plan the path and tabulate the rotation envelopes (deterministic in `seed`).

    Raises:
        PathPlanningError: the request is infeasible (see `planner.path_planning.plan_path`).
    """
    path = plan_path(scenario, seed)
    envelopes = {}
    for spec in scenario.primitives:
        _, prim = scenario_primitive(scenario, spec.name)
        if prim.kind != "rotation":
            continue
        hook = None if progress is None else functools.partial(progress, spec.name)
        envelopes[spec.name] = rotation_envelope(scenario, spec.name, scenario.tracking.envelope_samples, seed, hook)
    return TaskModel(path=path, envelopes=envelopes)


def primitive_feasibility(
    scenario: Scenario,
    part: PartGeometry,
    checker: WorkspaceChecker,
    robot_poses: tuple[Pose, Pose],
    t_ns: int,
    plans: dict[int, PrimitivePlan],
) -> Callable[[Action], str | None]:
    """The tracker's feasibility test: can the robots' transitions and the push be sequenced from here?

    A feasible action's plan is kept in `plans` under `id(action)`, so the chosen one is not planned twice.
    """

    def feasible(action: Action) -> str | None:
        _, prim = scenario_primitive(scenario, action.primitive)
        try:
            plans[id(action)] = plan_primitive(
                scenario, part, prim, action.distance_m, action.start, robot_poses, t_ns, checker=checker
            )
        except PlanningError as err:
            return str(err)
        return None

    return feasible


def run_task(scenario: Scenario, model: TaskModel, seed: int, run: int) -> RunResult:
    """One run of the task along the model's path (deterministic in seed and run)."""
    task = scenario.task
    if task is None or scenario.workspace is None:
        msg = f"scenario {scenario.name!r} has no task or workspace"
        raise PlanningError(msg)
    part = PartGeometry.from_spec(scenario.part)
    checker = WorkspaceChecker(scenario.workspace)
    world_rng, tracker_rng, park_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence([seed, run, 7]).spawn(3)
    )
    start = task.start
    world = SimWorld(scenario, part, world_rng, start, park_robots(scenario, part, start, checker, park_rng))
    loop = Lockstep(scenario, world, SimTracker(scenario.tracker, scenario.errors, BODIES, tracker_rng))
    tracker = PathTracker(scenario, part, model.path, checker, model.envelopes)
    bare = Footprint(part.vertices, part.circumradius_m)
    r = scenario.robot.radius_m
    window = scenario.control.sense_window_s
    records: list[PrimitiveRecord] = []
    trajectory: list[tuple[float, float, float]] = []
    touched = False
    outcome = "primitive_limit"

    def tick(plan: Any) -> None:
        nonlocal touched
        loop.tick(plan)
        trajectory.append(world.part_pose)
        centres = np.array([[rb.x_m, rb.y_m] for rb in world.robots])
        if not touched:
            part_ok = bool(checker.footprint_free(bare, np.array([world.part_pose]))[0])
            robots_ok = bool(np.all(checker.disks_free(centres, r)))
            touched = not (part_ok and robots_ok)

    def sense() -> tuple[float, float, float] | None:
        end = world.t_ns + round((window + 0.1) * NS)
        while world.t_ns < end:
            tick(None)
        est = loop.estimator.sense("part", world.t_ns, window)
        return None if est is None else (est.x_m, est.y_m, est.theta_rad)

    sensed = sense()
    for _ in range(scenario.tracking.max_primitives):
        if sensed is None:
            outcome = "stuck: the tracker lost the part"
            break
        t = world.t_ns
        robots = [loop.estimator.estimate(rid, t) for rid in ROBOTS]
        if robots[0] is None or robots[1] is None:
            outcome = "stuck: a robot is not tracked"
            break
        robot_poses = (
            (robots[0].x_m, robots[0].y_m, robots[0].theta_rad),
            (robots[1].x_m, robots[1].y_m, robots[1].theta_rad),
        )
        plans: dict[int, PrimitivePlan] = {}
        feasible = primitive_feasibility(scenario, part, checker, robot_poses, t, plans)

        decision = tracker.decide(sensed, feasible)
        if isinstance(decision, Done):
            outcome = "goal"
            break
        if isinstance(decision, Stuck):
            outcome = f"stuck: {decision.reason}"
            break
        plan = plans[id(decision)]
        loop.events.extend(plan.events)
        end = plan.schedules[0].t0_ns + round(max(s.duration_s for s in plan.schedules) * NS)
        while world.t_ns < end + round(0.3 * NS):
            tick(plan)
        after = sense()
        violation = after is not None and violates(decision, after, scenario)
        records.append(
            PrimitiveRecord(
                decision.primitive,
                decision.distance_m,
                decision.mode,
                decision.start,
                after if after is not None else (math.nan, math.nan, math.nan),
                violation,
            )
        )
        sensed = after
    goal = task.goal
    true = world.part_pose
    err_m = math.hypot(true[0] - goal[0], true[1] - goal[1])
    err_deg = math.degrees(abs(wrap_angle(true[2] - goal[2])))
    within = err_m <= task.goal_tolerance_m and math.radians(err_deg) <= task.goal_tolerance_rad
    if outcome == "goal" and not within:
        outcome = "missed_goal"
    events = Counter(e.kind for e in loop.events)
    return RunResult(
        run=run,
        success=outcome == "goal" and not touched,
        outcome=outcome,
        final_error_m=err_m,
        final_error_deg=err_deg,
        obstacle_contact=touched,
        primitives=tuple(records),
        model_violations=sum(p.violation for p in records),
        sim_time_s=world.t_s,
        events=dict(sorted(events.items())),
        trajectory=np.array(trajectory),
    )
