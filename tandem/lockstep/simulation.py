"""One primitive through the whole stack in lockstep simulation: tracker → estimator → follower → bases → mechanics.

A trial: the part sits at the origin; each robot is parked on the transition circle at a random angle; the
part is sensed (averaged over the sensing window), both schedules are planned from the sensed pose, the robots
execute them closing the loop on their own tracked poses only, and the part is sensed again at the end. The
sim clock is the world's; everything runs as fast as the CPU allows and the same seed gives the same bits.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.registry import DEFAULT_PROTOCOL, base_class
from estimator.cell_estimator import CellEstimator, filter_limits, marker_offsets
from executor.limits import transition_radius_m
from executor.robot_controller import RobotController, follower_gains
from executor.sequencer import plan_primitive
from executor.trajectory import reference_values
from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.se2 import relative
from geometry.units import NS
from messages.control import Event, Schedule
from messages.scenario import Scenario
from planner.bounds import Box
from planner.primitives import PrimitiveGeometry, scenario_primitive
from sim_backend.cell import simulated_cell
from sim_backend.cell_errors import run_generators
from sim_backend.tracker import FrameDelay, SimTracker
from sim_backend.world import SimWorld


@dataclass(frozen=True)
class TrialResult:
    """Outcome of one closed-loop trial.

    Attributes:
        trial: trial index.
        final: true final part pose in the sensed start frame (x [m], y [m], θ [rad]): what the bounds bound.
        measured: sensed final pose in the sensed start frame (what the paper's tracker measured).
        inside: `final` lies inside the bounds box (None without a box).
        contacts_held: once both robots carried load, both normal forces stayed > 0 while they pushed at speed.
        min_normal_N: smallest normal force over that window [N].
        max_force_N: largest contact force over the trial [N] (at most the bases' push limit).
        stall_steps: per robot, control periods it spent stalled (pushing at its limit, not advancing).
        rigid_force_max_N: largest force the rigid contact asked of a base that stalled instead [N] (0: none did).
        sim_time_s: simulated duration [s].
        solves: contact solves; `enumerations` of them enumerated every mode pair.
        enumerations: see `solves`.
        no_solution_steps: solves without any solution.
        events: count of events by kind.
        path: `(K, 3)` true part pose in the sensed start frame at every control tick.
    """

    trial: int
    final: tuple[float, float, float]
    measured: tuple[float, float, float]
    inside: bool | None
    contacts_held: bool
    min_normal_N: float
    max_force_N: float
    stall_steps: tuple[int, int]
    rigid_force_max_N: float
    sim_time_s: float
    solves: int
    enumerations: int
    no_solution_steps: int
    events: dict[str, int]
    path: F64 = field(repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        """JSON record of the trial (angles in degrees)."""
        return {
            "trial": self.trial,
            "final": [self.final[0], self.final[1], math.degrees(self.final[2])],
            "measured": [self.measured[0], self.measured[1], math.degrees(self.measured[2])],
            "inside": self.inside,
            "contacts_held": self.contacts_held,
            "min_normal_N": self.min_normal_N,
            "max_force": self.max_force_N,
            "stall_steps": list(self.stall_steps),
            "rigid_force_max": self.rigid_force_max_N,
            "sim_time_s": self.sim_time_s,
            "solves": self.solves,
            "enumerations": self.enumerations,
            "no_solution_steps": self.no_solution_steps,
            "events": self.events,
        }


class Lockstep:
    """The world, its tracker and the control stack, stepped together."""

    def __init__(
        self, scenario: Scenario, world: SimWorld, tracker: SimTracker, delay: FrameDelay | None = None
    ) -> None:
        """Args: `delay`: when frames reach the estimator (the run's latency and jitter, `CellErrors`); None: after
        the scenario's `tracker.latency_s`, no jitter (which draws nothing)."""
        self.scenario = scenario
        self.world = world
        self.tracker = tracker
        self.estimator = CellEstimator(scenario.bodies, filter_limits(scenario), marker_offsets(scenario))
        ctl = scenario.control
        self.substeps = max(1, round(scenario.tracker.rate_hz / ctl.rate_hz))
        self.dt_sub = 1.0 / (ctl.rate_hz * self.substeps)
        # The daemon's controller, one per robot: lockstep drives the bases exactly as the runtime does.
        self.controllers = [RobotController(rid, follower_gains(scenario, rid)) for rid in scenario.robot_ids]
        # The wheel speeds the simulated bases get are the ones their driver puts on the wire (the runtime's sim
        # cell drives Create 2 emulators through the Create 2 driver: Drive Direct's whole mm/s).
        self.quantize = base_class(DEFAULT_PROTOCOL).quantize
        self.events: list[Event] = []
        # Frames held back for the tracker's latency: (delivery time, capture time, bodies as (name, x, y, θ)).
        # Raw tuples rather than `TrackerFrame`s: nothing but the estimator reads them, and building the frame
        # objects was a tenth of a tick.
        self._pending: deque[tuple[int, int, list[tuple[str, float, float, float]]]] = deque()
        self._schedules: Sequence[Schedule] | None = None
        self._delay = (
            delay if delay is not None else FrameDelay(scenario.tracker.latency_s, 0.0, np.random.default_rng(0))
        )
        # The daemons control on the newest frame's capture time (the cell clock as their frames tell it), not on
        # the world's: with a late tracker the schedule runs that much late, as it does in the runtime.
        self._t_frame = 0
        self.ticks: list[tuple[float, float, float]] = []

    def tick(self, schedules: Sequence[Schedule] | None) -> None:
        """One control period: commands from the estimates, one solve, the world and tracker sub-stepped.

        Args:
            schedules: one per robot (r1, r2), or None to let the robots rest; a new sequence object hands the
                controllers new schedules.
        """
        w = self.world
        if schedules is not self._schedules:
            for j, ctl in enumerate(self.controllers):
                ctl.set_schedule(None if schedules is None else schedules[j])
            self._schedules = schedules
        for j, (rid, ctl) in enumerate(zip(self.scenario.robot_ids, self.controllers, strict=True)):
            # The controller reads the pose and its staleness only: no velocity fit, no message objects.
            left, right, _, _, events = ctl.tick_pose(self.estimator.newest_pose(rid, self._t_frame), self._t_frame)
            if events:
                self.events.extend(events)
            w.command(j, *self.quantize(left, right))
        dt_sub = self.dt_sub
        w.solve(dt_sub * self.substeps)
        if w.events:
            self.events.extend(w.events)
            w.events.clear()
        delivery = self._delay.delivery_ns
        pending = self._pending
        samples, update = self.tracker.samples, self.estimator.update_samples
        for _ in range(self.substeps):
            w.advance(dt_sub)
            now = w.t_ns
            pending.append((delivery(now), now, samples(w.truth())))
            while pending and pending[0][0] <= now:
                _, t_frame, bodies = pending.popleft()
                self._t_frame = t_frame
                raised = update(t_frame, bodies)
                if raised:
                    self.events.extend(raised)
        self.ticks.append(w.part_pose)

    def run_for(self, seconds: float, schedules: Sequence[Schedule] | None = None) -> None:
        """Tick for `seconds` of world time."""
        end = self.world.t_ns + round(seconds * NS)
        while self.world.t_ns < end:
            self.tick(schedules)


def parking_poses(
    scenario: Scenario, part: PartGeometry, prim: PrimitiveGeometry, rng: np.random.Generator
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Robots on the transition circle around the part at the origin, each within ±60° of its approach ray."""
    radius = transition_radius_m(scenario, part)
    base = [
        math.atan2(*(prim.start_centres[j] - scenario.control.lead_in_m * prim.headings[j])[::-1]) for j in range(2)
    ]
    min_sep = 2.5 * scenario.robot.radius_m / radius
    for _ in range(100):
        ang = [b + math.radians(float(rng.uniform(-60.0, 60.0))) for b in base]
        if abs(math.remainder(ang[0] - ang[1], 2.0 * math.pi)) > min_sep:
            break
    poses = [(radius * math.cos(a), radius * math.sin(a), a + math.pi) for a in ang]
    return poses[0], poses[1]


def run_trial(
    scenario: Scenario, primitive: str, distance_m: float, seed: int, trial: int, box: Box | None
) -> TrialResult:
    """One closed-loop trial of `primitive` for robot travel `distance_m` (deterministic in seed and trial)."""
    part, prim = scenario_primitive(scenario, primitive)
    generators = run_generators([seed, trial])
    parked = parking_poses(scenario, part, prim, generators[2])
    sim = simulated_cell(scenario, part, seed, generators, (0.0, 0.0, 0.0), parked)
    world = sim.world
    loop = Lockstep(scenario, world, sim.tracker, sim.delay)
    window = scenario.control.sense_window_s
    loop.run_for(window + 0.1)
    # Wait for the tracker to see every body (a real cell does the same), but not forever.
    waited = 0.0
    while True:
        t = world.t_ns
        sensed = loop.estimator.sense("part", t, window)
        robots = [loop.estimator.estimate(r, t) for r in scenario.robot_ids]
        if sensed is not None and robots[0] is not None and robots[1] is not None:
            break
        if waited > 10.0 * window:
            msg = f"the tracker saw no pose of the part or a robot for {waited:.1f} s before the primitive"
            raise RuntimeError(msg)
        loop.run_for(window)
        waited += window
    start = (sensed.x_m, sensed.y_m, sensed.theta_rad)
    plan = plan_primitive(
        scenario,
        part,
        prim,
        distance_m,
        start,
        ((robots[0].x_m, robots[0].y_m, robots[0].theta_rad), (robots[1].x_m, robots[1].y_m, robots[1].theta_rad)),
        t,
    )
    loop.events.extend(plan.events)
    push_from = plan.schedules[0].t0_ns + round(plan.push_start_s * NS)
    end = plan.schedules[0].t0_ns + round(max(s.duration_s for s in plan.schedules) * NS)
    # "Both contacts held": from the first step where both robots carry load while pushing at speed (one robot
    # touches first: the approach transient of docs/physics.md §6.2), both normal forces stay > 0 until the
    # robots slow down at the end of the push.
    both = False
    held = True
    min_normal = math.inf
    cruise = prim.speed
    s1, s2 = plan.schedules[0], plan.schedules[1]
    while world.t_ns < end + round(0.3 * NS):
        loop.tick(plan.schedules)
        if world.t_ns < push_from:
            continue
        # Fields 8, 2 and 3 of a reference: push, vx, vy.
        r1, r2 = reference_values(s1, world.t_ns), reference_values(s2, world.t_ns)
        # The robots at speed: a pivot's robot (speed 0) holds, so the faster one's reference decides.
        at_speed = max(math.hypot(r1[2], r1[3]), math.hypot(r2[2], r2[3])) > 0.2 * cruise
        if not (r1[8] and r2[8] and at_speed):
            continue
        ln = world.contact_normals()
        both |= min(ln) > 0.0
        if both:
            min_normal = min(min_normal, *ln)
            held &= min(ln) > 0.0
    loop.run_for(window + 0.1)
    t = world.t_ns
    after = loop.estimator.sense("part", t, window)
    final = relative(start, world.part_pose)
    nan = math.nan
    measured = relative(start, (after.x_m, after.y_m, after.theta_rad)) if after is not None else (nan, nan, nan)
    inside = None if box is None else bool(box.contains(np.array([final]))[0])
    path = np.array([relative(start, p) for p in loop.ticks])
    events = Counter(e.kind for e in loop.events)
    if world.wheel_clips:
        events["wheel_clip"] = world.wheel_clips
    log = world.log
    return TrialResult(
        trial=trial,
        final=final,
        measured=measured,
        inside=inside,
        contacts_held=both and held,
        min_normal_N=min_normal if math.isfinite(min_normal) else 0.0,
        max_force_N=log.max_force_N,
        stall_steps=(log.stall_steps[0], log.stall_steps[1]),
        rigid_force_max_N=log.rigid_force_max_N,
        sim_time_s=world.t_s,
        solves=log.steps,
        enumerations=log.enumerations,
        no_solution_steps=log.no_solution_steps,
        events=dict(sorted(events.items())),
        path=path,
    )
