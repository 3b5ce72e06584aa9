"""The coordinator: senses the part, decides the next primitive, sends both schedules, waits, senses again.

It follows the same loop as the lockstep task (`tandem.task.run_task`) with the same planner, tracker and
sequencer; what differs is that time is the cell clock carried by the tracker frames, and that anything
going wrong (a robot's liveliness token gone, the tracker silent, an e-stop, a robot reporting a stop during a
primitive) aborts the task: an e-stop goes out so both robots stop, and the reason is an event.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from estimator.cell_estimator import CellEstimator, filter_limits
from executor.sequencer import PrimitivePlan
from geometry.part import PartGeometry
from geometry.units import NS
from messages.control import Event
from messages.keys import CellKeys
from messages.runtime import BaseState, BaseStatus, BodyState, Estimate, EStop, Plan, PlannedPush
from messages.scenario import Scenario
from messages.tracker import TrackerFrame
from planner.tracking import Done, PathTracker, Stuck, violates
from planner.workspace import WorkspaceChecker
from tandem.bus import Bus
from tandem.lockstep import BODIES, ROBOTS
from tandem.task import PrimitiveRecord, TaskModel, primitive_feasibility

_log = logging.getLogger(__name__)


class TaskAbortedError(RuntimeError):
    """The task stopped on a fault; both robots were told to stop."""


@dataclass
class CoordinatorResult:
    """How the task ended, as the coordinator saw it.

    Attributes:
        outcome: `goal`, `stuck: …`, `aborted: …` or `primitive_limit`.
        primitives: the executed primitives.
        sensed_final: last sensed part pose, or None.
        cell_time_s: cell-clock time from the first to the last frame used [s].
    """

    outcome: str
    primitives: list[PrimitiveRecord] = field(default_factory=list)
    sensed_final: tuple[float, float, float] | None = None
    cell_time_s: float = 0.0


@dataclass(frozen=True)
class CoordinatorSettings:
    """Fault limits.

    Attributes:
        tracker_timeout_s: no tracker frame for this long (wall clock) aborts [s].
        start_timeout_s: waiting this long for robots and tracker at the start aborts [s].
        start_delay_s: schedules start this long after they are sent (cell clock) [s].
    """

    tracker_timeout_s: float = 1.0
    start_timeout_s: float = 30.0
    start_delay_s: float = 0.3


class Coordinator:
    """Runs one task over the bus."""

    def __init__(
        self,
        scenario: Scenario,
        model: TaskModel,
        bus: Bus,
        keys: CellKeys,
        settings: CoordinatorSettings | None = None,
        wall: Callable[[], float] = time.monotonic,
        pushes: tuple[PlannedPush, ...] = (),
    ) -> None:
        """A coordinator for `scenario` along `model`'s path; `pushes` is the nominal plan it publishes."""
        self.pushes = pushes
        self.scenario = scenario
        self.model = model
        self.bus = bus
        self.keys = keys
        self.settings = settings or CoordinatorSettings()
        self.wall = wall
        self.estimator = CellEstimator(BODIES, filter_limits(scenario))
        self._cond = threading.Condition()
        self._t_ns = -1
        self._last_frame_wall = wall()
        self._alive: dict[str, bool] = dict.fromkeys(ROBOTS, False)
        self._fault = ""
        self.last_status: dict[str, BaseStatus] = {}  # each robot's newest, for the run's summary
        self._active = False
        self.events: list[Event] = []

    def start(self) -> None:
        """Subscribe and declare the coordinator's liveliness token."""
        k = self.keys
        self.bus.subscribe(k.tracker_frame, TrackerFrame, lambda _k, f: self._on_frame(f))
        self.bus.subscribe(k.estop, EStop, lambda _k, e: self._on_estop(e))
        for rid in ROBOTS:
            self.bus.watch_liveliness(k.robot(rid, "alive"), functools.partial(self._on_alive_key, rid))
            self.bus.subscribe(k.robot(rid, "status"), BaseStatus, lambda _k, s: self._on_status(s))
        self.bus.declare_token(k.coordinator_alive)

    # -- inputs ------------------------------------------------------------------------------------------

    def _on_frame(self, frame: TrackerFrame) -> None:
        with self._cond:
            self.estimator.update(frame)
            self._t_ns = max(self._t_ns, frame.t_ns)
            self._last_frame_wall = self.wall()
            self._cond.notify_all()

    def _on_estop(self, estop: EStop) -> None:
        if estop.source != "coordinator":
            self._set_fault(f"e-stop from {estop.source}: {estop.reason}")

    def _on_alive_key(self, robot: str, _key: str, alive: bool) -> None:
        self._on_alive(robot, alive)

    def _on_alive(self, robot: str, alive: bool) -> None:
        with self._cond:
            was = self._alive[robot]
            self._alive[robot] = alive
            self._cond.notify_all()
        if was and not alive:
            self._set_fault(f"robot {robot} lost")

    def _on_status(self, status: BaseStatus) -> None:
        self.last_status[status.robot] = status
        if status.state in (BaseState.STOPPED, BaseState.DISCONNECTED) and self._active:
            self._set_fault(f"robot {status.robot} stopped: {status.reason}")

    def _set_fault(self, reason: str) -> None:
        with self._cond:
            if not self._fault:
                self._fault = reason
            self._cond.notify_all()

    # -- waiting -----------------------------------------------------------------------------------------

    def _check(self) -> None:
        if self._fault:
            raise TaskAbortedError(self._fault)
        silent = self.wall() - self._last_frame_wall
        if silent > self.settings.tracker_timeout_s:
            self._fault = f"no tracker frame for {silent:.1f} s"
            raise TaskAbortedError(self._fault)

    def wait_for_cell(self) -> None:
        """Wait until both robots are alive and every body has been seen."""
        deadline = self.wall() + self.settings.start_timeout_s
        with self._cond:
            while True:
                if self._fault:
                    raise TaskAbortedError(self._fault)
                ready = all(self._alive.values()) and self._t_ns >= 0
                if ready and all(self.estimator.estimate(b, self._t_ns) is not None for b in BODIES):
                    return
                if self.wall() > deadline:
                    missing = [r for r, a in self._alive.items() if not a]
                    msg = f"cell not ready after {self.settings.start_timeout_s:g} s (robots missing: {missing})"
                    raise TaskAbortedError(msg)
                self._cond.wait(0.05)

    def wait_until(self, t_ns: int) -> int:
        """Block until the cell clock reaches `t_ns`; returns the cell time then."""
        with self._cond:
            while self._t_ns < t_ns:
                self._check()
                self._cond.wait(0.05)
            self._check()
            return self._t_ns

    def now(self) -> int:
        """Cell time of the newest frame [ns]."""
        with self._cond:
            return self._t_ns

    # -- the task ----------------------------------------------------------------------------------------

    def _sense(self) -> tuple[float, float, float] | None:
        window = self.scenario.control.sense_window_s
        t = self.wait_until(self.now() + round((window + 0.1) * NS))
        with self._cond:
            est = self.estimator.sense("part", t, window)
            bodies = [(b, self.estimator.estimate(b, t)) for b in BODIES]
        states = tuple(
            BodyState(name, e.x_m, e.y_m, e.theta_rad, e.vx_m_s, e.vy_m_s, e.omega_rad_s, e.age_s, e.stale)
            for name, e in bodies
            if e is not None
        )
        self.bus.publish(self.keys.estimate, Estimate(t, states))
        return None if est is None else (est.x_m, est.y_m, est.theta_rad)

    def _robot_poses(self, t: int) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
        with self._cond:
            ests = [self.estimator.estimate(r, t) for r in ROBOTS]
        if ests[0] is None or ests[1] is None:
            return None
        return (ests[0].x_m, ests[0].y_m, ests[0].theta_rad), (ests[1].x_m, ests[1].y_m, ests[1].theta_rad)

    def publish_plan(self) -> None:
        """Publish the part's path and the nominal pushes."""
        path = self.model.path
        self.bus.publish(
            self.keys.plan,
            Plan(max(self.now(), 0), self.scenario.name, path.states, self.pushes, path.planning_time_s),
        )

    def run(self) -> CoordinatorResult:
        """The whole task; never raises for a fault (the outcome says `aborted: …`)."""
        result = CoordinatorResult(outcome="primitive_limit")
        t_first = max(self.now(), 0)
        try:
            self.wait_for_cell()
            t_first = self.now()
            self.publish_plan()
            self._loop(result)
        except TaskAbortedError as err:
            result.outcome = f"aborted: {err}"
            self.bus.publish(self.keys.estop, EStop(max(self.now(), 0), "coordinator", str(err)))
            self._event("abort", str(err))
        result.cell_time_s = max(0, self.now() - t_first) / NS
        return result

    def _loop(self, result: CoordinatorResult) -> None:
        sc = self.scenario
        part = PartGeometry.from_spec(sc.part)
        assert sc.workspace is not None
        checker = WorkspaceChecker(sc.workspace)
        tracker = PathTracker(sc, part, self.model.path, checker, self.model.envelopes)
        sensed = self._sense()
        result.sensed_final = sensed
        for _ in range(sc.tracking.max_primitives):
            if sensed is None:
                result.outcome = "stuck: the tracker lost the part"
                return
            t = self.now()
            robots = self._robot_poses(t)
            if robots is None:
                result.outcome = "stuck: a robot is not tracked"
                return
            plans: dict[int, PrimitivePlan] = {}
            decision = tracker.decide(sensed, primitive_feasibility(sc, part, checker, robots, t, plans))
            if isinstance(decision, Done):
                result.outcome = "goal"
                return
            if isinstance(decision, Stuck):
                result.outcome = f"stuck: {decision.reason}"
                return
            plan = plans[id(decision)]
            # Planning took wall time; the robots rest meanwhile, so the schedules are re-anchored to start now.
            t0 = self.now() + round(self.settings.start_delay_s * NS)
            schedules = [dataclasses.replace(s, t0_ns=t0) for s in plan.schedules]
            for e in plan.events:
                self._event(e.kind, e.detail)
            self._active = True
            for s in schedules:
                self.bus.publish(self.keys.robot(s.robot, "schedule"), s)
            end = t0 + round(max(s.duration_s for s in schedules) * NS)
            self.wait_until(end + round(0.3 * NS))
            self._active = False
            after = self._sense()
            violation = after is not None and violates(decision, after, sc)
            if violation:
                self._event("model_violation", f"{decision.primitive} d={decision.distance_m:.3f} m")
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

    def _event(self, kind: str, detail: str) -> None:
        e = Event(max(self.now(), 0), "coordinator", kind, detail)
        self.events.append(e)
        _log.info("coordinator %s: %s", kind, detail)
        self.bus.publish(self.keys.events, e)
