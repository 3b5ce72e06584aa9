"""The one task loop: sense → decide → schedule → execute and wait → check, until the goal or a stop.

`TaskLoop` makes every decision of a task run and keeps its records; a `Cell` is where the loop runs. The
lockstep simulated world (`tandem.lockstep.cell.LockstepCell`, what `tandem trials` measures) and the
coordinator on the bus (`tandem.cell.coordinator.Coordinator`, what `tandem run` runs on the sim backend or on
hardware) are the two cells. Neither contains a decision, so the trial tables validate the loop the runtime
runs.

A cell senses and moves; it never chooses. What a cell may do on its own is stop: a fault it sees (a robot
lost, the tracker silent, an e-stop) raises `TaskAbortedError` out of any of its calls, after the cell has stopped the
robots itself, and the loop ends the task `aborted: …`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from estimator.heading_bias import HeadingBias
from executor.errors import PlanningError
from executor.sequencer import PrimitivePlan, plan_primitive
from geometry.part import PartGeometry
from geometry.se2 import Pose, wrap_angle
from geometry.units import NS
from messages.control import Schedule
from messages.scenario import Scenario, TaskSpec
from planner.primitives import PrimitiveGeometry, scenario_primitive
from planner.tracking import Action, Done, PathTracker, Stuck, violates
from planner.workspace import WorkspaceChecker
from tandem.errors import TandemError
from tandem.task.model import TaskModel

SETTLE_S = 0.3
"""After the longer schedule ends, the robots rest this long before the part is sensed [s; cell clock]: the
follower's last correction and the tracker's latency die out."""


BIAS_NEWS_RAD = math.radians(0.25)
"""A new estimate of the tracker's heading bias is an event when it moved this far from the last one said."""

SENSE_MARGIN_S = 0.1
"""A cell senses for the window plus this, so the window holds only frames taken at rest [s]."""


class TaskAbortedError(TandemError, RuntimeError):
    """The cell stopped the task on a fault (both robots were told to stop); the message says why."""


class Cell(Protocol):
    """Where a task runs: what the loop can sense and make happen, on the cell's clock.

    Every method may raise `TaskAbortedError`.
    """

    @property
    def start_delay_ns(self) -> int:
        """How long after `now_ns()` a schedule can start, so that both robots have it [ns]."""
        ...

    def now_ns(self) -> int:
        """The cell clock [ns]."""
        ...

    def sense_part(self, window_s: float) -> Pose | None:
        """Let `window_s` (plus a margin) of cell time pass and return the window-averaged part pose.

        None when the tracker did not see the part.
        """
        ...

    def robot_poses(self) -> tuple[Pose, Pose] | None:
        """The newest estimates of robots r1 and r2 (x, y, ψ), or None when either is not tracked."""
        ...

    def execute(self, schedules: Sequence[Schedule], until_ns: int) -> None:
        """Hand each robot its schedule and return once the cell clock reaches `until_ns`."""
        ...

    def publish(self, kind: str, detail: str) -> None:
        """Report an event of the task (the cell stamps, logs and records it)."""
        ...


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
class Decision:
    """One decision of the loop and what it was made from.

    Attributes:
        sensed: the sensed part pose the tracker decided from.
        robots: the robots' estimated poses the sequencer planned from.
        choice: the primitive pushed (`x+` …), `done`, or `stuck: <reason>`.
        distance_m: the push's robot travel [m] (0 without a push).
        mode: the tracker's mode of the push (`orient`, `lateral`, `advance`; "" without a push).
    """

    sensed: Pose
    robots: tuple[Pose, Pose]
    choice: str
    distance_m: float = 0.0
    mode: str = ""


@dataclass(frozen=True)
class Progress:
    """Where the task stands, reported before each primitive and after the last sense.

    Attributes:
        primitive: 1-based index of the primitive about to run (the count done after the last).
        planned: primitives in the nominal plan (0 when unknown).
        name: the primitive about to run ("" after the last).
        distance_to_goal_m, heading_to_goal_deg: sensed part pose against the goal.
        cell_time_s: cell time since the loop started [s].
    """

    primitive: int
    planned: int
    name: str
    distance_to_goal_m: float
    heading_to_goal_deg: float
    cell_time_s: float


@dataclass
class LoopResult:
    """How the task ended, as the loop saw it.

    Attributes:
        outcome: `goal`, `stuck: …`, `aborted: …` or `primitive_limit`.
        primitives: the executed primitives.
        decisions: every decision with its inputs, in order.
        sensed_final: the last sensed part pose, or None.
        cell_time_s: cell time from the loop's start to its end [s].
    """

    outcome: str = "primitive_limit"
    primitives: list[PrimitiveRecord] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    sensed_final: Pose | None = None
    cell_time_s: float = 0.0

    @property
    def model_violations(self) -> int:
        """Primitives whose sensed outcome left their predicted box."""
        return sum(p.violation for p in self.primitives)


def primitive_feasibility(
    scenario: Scenario,
    part: PartGeometry,
    checker: WorkspaceChecker,
    robot_poses: tuple[Pose, Pose],
    t_ns: int,
    plans: dict[int, PrimitivePlan],
    heading_bias: HeadingBias | None = None,
) -> Callable[[Action], str | None]:
    """The tracker's feasibility test: can the robots' transitions and the push be sequenced from here?

    A feasible action's plan is kept in `plans` under `id(action)`, so the chosen one is not planned twice.
    With `heading_bias`, the robots are placed for the action's start turned back by its estimate.
    """

    def feasible(action: Action) -> str | None:
        _, prim = scenario_primitive(scenario, action.primitive)
        placed_for = action.start if heading_bias is None else heading_bias.placement(action.primitive, action.start)
        try:
            plans[id(action)] = plan_primitive(
                scenario, part, prim, action.distance_m, placed_for, robot_poses, t_ns, checker=checker
            )
        except PlanningError as err:
            return str(err)
        return None

    return feasible


class TaskLoop:
    """The task along a model's path, in any cell."""

    def __init__(
        self,
        scenario: Scenario,
        model: TaskModel,
        cell: Cell,
        planned: int = 0,
        progress: Callable[[Progress], None] | None = None,
    ) -> None:
        """A loop for `scenario` along `model`'s path in `cell`.

        Args:
            scenario: the resolved scenario (must have a task and a workspace).
            model: the planned path and the rotation envelopes.
            cell: where the task runs.
            planned: primitives in the nominal plan, for progress reports.
            progress: called before each primitive and once at the end.

        Raises:
            PlanningError: the scenario has no task or workspace.
        """
        if scenario.task is None or scenario.workspace is None:
            msg = f"scenario {scenario.name!r} has no task or workspace"
            raise PlanningError(msg)
        self.scenario = scenario
        self.task: TaskSpec = scenario.task
        self.model = model
        self.cell = cell
        self.planned = planned
        self.progress = progress
        self.part = PartGeometry.from_spec(scenario.part)
        self.checker = WorkspaceChecker(scenario.workspace)
        self._told_bias: dict[str, float] = {}  # per primitive, the heading bias last said in an event [rad]

    def run(self) -> LoopResult:
        """Run the task to its end; a `TaskAbortedError` ends it `aborted: …` (never raised)."""
        result = LoopResult()
        t_first = self.cell.now_ns()
        try:
            self._run(result, t_first)
        except TaskAbortedError as err:
            result.outcome = f"aborted: {err}"
            self.cell.publish("abort", str(err))
        result.cell_time_s = max(0, self.cell.now_ns() - t_first) / NS
        return result

    def _report(self, result: LoopResult, name: str, sensed: Pose, t_first: int) -> None:
        if self.progress is None:
            return
        goal = self.task.goal
        self.progress(
            Progress(
                primitive=len(result.primitives) + (1 if name else 0),
                planned=self.planned,
                name=name,
                distance_to_goal_m=math.hypot(sensed[0] - goal[0], sensed[1] - goal[1]),
                heading_to_goal_deg=math.degrees(wrap_angle(goal[2] - sensed[2])),
                cell_time_s=max(0, self.cell.now_ns() - t_first) / NS,
            )
        )

    def _learn_bias(self, bias: HeadingBias, primitive: str, placed_for: Pose, after: Pose) -> None:
        m = bias.observe(primitive, placed_for, after)
        if m is None:
            self.cell.publish(
                "heading_bias_rejected",
                f"an aligning push turned the part {math.degrees(wrap_angle(after[2] - placed_for[2])):+.1f}° "
                f"against its robots' line, beyond 2 E_θ: not a tracker bias, left out",
            )
        elif abs(bias.estimate_rad(primitive) - self._told_bias.get(primitive, 0.0)) >= BIAS_NEWS_RAD:
            # Said when it moves by a quarter degree, not at every push: the median moves a little each time.
            now = self._told_bias[primitive] = bias.estimate_rad(primitive)
            self.cell.publish(
                "heading_bias",
                f"{primitive}: the part's sensed heading reads {math.degrees(now):+.2f}° against its robots' line "
                f"({len(bias.samples.get(primitive, []))} of its {bias.count} aligning pushes): its robots are "
                "placed for it",
            )

    def _run(self, result: LoopResult, t_first: int) -> None:
        sc, cell = self.scenario, self.cell
        tracker = PathTracker(sc, self.part, self.model.path, self.checker, self.model.envelopes)
        window = sc.control.sense_window_s
        bias = HeadingBias(sc.errors.E_theta_rad, sc.tracking.heading_bias_pushes)
        sensed = cell.sense_part(window)
        result.sensed_final = sensed
        for _ in range(sc.tracking.max_primitives):
            if sensed is None:
                result.outcome = "stuck: the tracker lost the part"
                return
            robots = cell.robot_poses()
            if robots is None:
                result.outcome = "stuck: a robot is not tracked"
                return
            plans: dict[int, PrimitivePlan] = {}
            t = cell.now_ns()
            feasible = primitive_feasibility(sc, self.part, self.checker, robots, t, plans, bias)
            decision = tracker.decide(sensed, feasible)
            if isinstance(decision, Done):
                result.decisions.append(Decision(sensed, robots, "done"))
                result.outcome = "goal"
                self._report(result, "", sensed, t_first)
                return
            if isinstance(decision, Stuck):
                result.decisions.append(Decision(sensed, robots, f"stuck: {decision.reason}"))
                result.outcome = f"stuck: {decision.reason}"
                self._report(result, "", sensed, t_first)
                return
            result.decisions.append(Decision(sensed, robots, decision.primitive, decision.distance_m, decision.mode))
            self._report(result, decision.primitive, sensed, t_first)
            plan = plans[id(decision)]
            placed_for = bias.placement(decision.primitive, decision.start)  # as `feasible` placed the robots
            if decision.tube_m > self.task.E_p_m:
                cell.publish(
                    "tube_widened",
                    f"{decision.mode} {decision.primitive} d={decision.distance_m:.3f} m: no push kept its box within "
                    f"E_p = {self.task.E_p_m:g} m of the path; this one within {decision.tube_m:g} m",
                )
            for e in plan.events:
                cell.publish(e.kind, e.detail)
            # Deciding took time on a real cell while the robots rested: the schedules start from now.
            t0 = cell.now_ns() + cell.start_delay_ns
            schedules = [dataclasses.replace(s, t0_ns=t0) for s in plan.schedules]
            end = t0 + round(max(s.duration_s for s in schedules) * NS)
            cell.execute(schedules, end + round(SETTLE_S * NS))
            after = cell.sense_part(window)
            if after is not None and aligns_heading(scenario_primitive(sc, decision.primitive)[1]):
                self._learn_bias(bias, decision.primitive, placed_for, after)
            violation = after is not None and violates(decision, after, sc)
            if violation:
                cell.publish("model_violation", f"{decision.primitive} d={decision.distance_m:.3f} m")
            nan = (math.nan, math.nan, math.nan)
            result.primitives.append(
                PrimitiveRecord(
                    decision.primitive,
                    decision.distance_m,
                    decision.mode,
                    decision.start,
                    after if after is not None else nan,
                    violation,
                )
            )
            result.sensed_final = after
            sensed = after
        if sensed is not None:
            self._report(result, "", sensed, t_first)


def aligns_heading(prim: PrimitiveGeometry) -> bool:
    """Whether a push of `prim` leaves the part's heading on its robots' line: a translation whose two
    contacts lie on parallel edges (one edge, or two parallel ones), so that both disks touching fix it."""
    n = prim.normals
    return prim.kind == "translation" and float(n[0] @ n[1]) > 1.0 - 1e-9


@dataclass(frozen=True)
class Judgement:
    """A finished task judged against the truth (the simulation's, or the sensed pose on hardware).

    Attributes:
        outcome: the loop's outcome, `missed_goal` when it said `goal` but the pose is off.
        success: `goal` within tolerance and no obstacle contact.
        final_error_m, final_error_deg: final pose against the goal.
    """

    outcome: str
    success: bool
    final_error_m: float
    final_error_deg: float


def judge(task: TaskSpec, outcome: str, final_pose: Pose, obstacle_contact: bool) -> Judgement:
    """Judge a loop's outcome by the final pose (NaN when unknown) and whether anything touched an obstacle."""
    goal = task.goal
    err_m = math.hypot(final_pose[0] - goal[0], final_pose[1] - goal[1])
    err_deg = math.degrees(abs(wrap_angle(final_pose[2] - goal[2]))) if math.isfinite(final_pose[2]) else math.nan
    within = err_m <= task.goal_tolerance_m and math.radians(err_deg) <= task.goal_tolerance_rad
    if outcome == "goal" and not within:
        outcome = "missed_goal"
    return Judgement(outcome, outcome == "goal" and not obstacle_contact, err_m, err_deg)
