"""How well the robots follow their schedules on a simulated cell: the figure a calibration must improve.

Both robots run one primitive's schedules (planned from the tracker's view, as in a trial) in the simulated
cell of the seed, its `[sim_cell]` errors included, with the part out of the way, so what is measured is the
following alone: the distance of each true axle centre from its reference at every control tick, in world
time. The scenario's `[calibration]` is what the control knows of the cell; the cell's errors are the same
with and without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from executor.sequencer import plan_primitive
from executor.trajectory import reference_values
from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.units import NS
from messages.control import Schedule, Segment, SegmentKind
from messages.scenario import Scenario
from planner.primitives import scenario_primitive
from sim_backend.cell import AWAY_M, simulated_cell
from sim_backend.cell_errors import run_generators
from tandem.lockstep.simulation import Lockstep, parking_poses


@dataclass(frozen=True)
class TrackingError:
    """Following errors of one run.

    Attributes:
        rms_m: per robot, RMS distance of the axle centre from its reference over the schedule [m].
        max_m: per robot, the largest [m].
    """

    rms_m: tuple[float, float]
    max_m: tuple[float, float]


def tracking_error(scenario: Scenario, seed: int, primitive: str = "x+", distance_m: float = 0.5) -> TrackingError:
    """Run `primitive`'s schedules on the simulated cell of `seed` and measure how closely they are followed."""
    part, prim = scenario_primitive(scenario, primitive)
    generators = run_generators([seed, 0, 17])
    robots = parking_poses(scenario, part, prim, generators[2])
    sim = simulated_cell(scenario, part, seed, generators, (AWAY_M, AWAY_M, 0.0), robots)
    world = sim.world
    loop = Lockstep(scenario, world, sim.tracker, sim.delay)
    loop.run_for(scenario.control.sense_window_s + 0.2)
    t = world.t_ns
    seen = [loop.estimator.estimate(r, t) for r in scenario.robot_ids]
    if seen[0] is None or seen[1] is None:
        msg = "the tracker saw no pose of a robot before the schedules"
        raise RuntimeError(msg)
    poses = tuple((e.x_m, e.y_m, e.theta_rad) for e in seen if e is not None)
    # Planned for the part where the robots can reach it, then run without it: the references are the same.
    plan = plan_primitive(scenario, part, prim, distance_m, (0.0, 0.0, 0.0), (poses[0], poses[1]), t)
    end = plan.schedules[0].t0_ns + round(max(s.duration_s for s in plan.schedules) * NS)
    sq: list[list[float]] = [[], []]
    while world.t_ns < end:
        loop.tick(plan.schedules)
        now = world.t_ns
        for j, (r, s) in enumerate(zip(world.robots, plan.schedules, strict=True)):
            ref = reference_values(s, now)
            sq[j].append((r.x_m - ref[0]) ** 2 + (r.y_m - ref[1]) ** 2)
    rms = tuple(float(math.sqrt(np.mean(e))) for e in sq)
    peak = tuple(float(math.sqrt(max(e))) for e in sq)
    return TrackingError((rms[0], rms[1]), (peak[0], peak[1]))


@dataclass(frozen=True)
class StartSkew:
    """How far apart the two robots start a common motion, as the tracker sees it.

    Attributes:
        onsets_s: per robot, when its motion began, fitted to the tracker's poses [s after the common start].
        skew_s: |onset of r2 − onset of r1| [s].
        speed_m_s: the common motion's cruise speed [m/s].
        lead_m: the distance one robot is ahead of the other at cruise: skew × speed [m], what E_d bounds.
    """

    onsets_s: tuple[float, float]
    skew_s: float
    speed_m_s: float
    lead_m: float


def _onset(times: F64, along: F64, accel: float, speed: float) -> float:
    """The start time of a trapezoid from rest (accel, then cruise) fitted to positions along its line: the
    least-squares offset for each candidate on a 1 ms grid, the best candidate kept."""
    best_t, best_err = 0.0, math.inf
    ramp = speed / accel
    for t_on in np.arange(float(times[0]) - 0.3, float(times[-1]), 0.001):
        dt = np.clip(times - t_on, 0.0, None)
        s = np.where(dt < ramp, 0.5 * accel * dt * dt, 0.5 * accel * ramp * ramp + speed * (dt - ramp))
        offset = float(np.mean(along - s))
        err = float(np.sum((along - s - offset) ** 2))
        if err < best_err:
            best_t, best_err = float(t_on), err
    return best_t


def skew_schedules(
    scenario: Scenario,
    starts: tuple[tuple[float, float, float], ...],
    t0_ns: int,
    speed_m_s: float = 0.1,
    hold_s: float = 1.0,
    length_m: float = 0.4,
) -> tuple[Schedule, ...]:
    """Each robot holds where it stands (`starts`, axle poses) for `hold_s` from `t0_ns`, then drives `length_m`
    straight ahead at `speed_m_s`: one common start, as a primitive's robots have."""
    accel = scenario.control.accel_m_s2
    move_s = length_m / speed_m_s + speed_m_s / accel
    return tuple(
        Schedule(
            rid,
            "skew",
            length_m,
            t0_ns,
            (
                Segment(SegmentKind.HOLD, 0.0, hold_s, x, y, heading_rad=th),
                Segment(
                    SegmentKind.LINE,
                    hold_s,
                    move_s,
                    x,
                    y,
                    heading_rad=th,
                    length_m=length_m,
                    speed_m_s=speed_m_s,
                    accel_m_s2=accel,
                ),
            ),
        )
        for rid, (x, y, th) in zip(scenario.robot_ids, starts, strict=True)
    )


def skew_from_tracks(
    tracks: tuple[list[tuple[float, float]], ...], accel_m_s2: float, speed_m_s: float = 0.1, hold_s: float = 1.0
) -> StartSkew:
    """The skew from each robot's track, (time after the common start [s], distance along its line [m]): each
    onset fitted from half a second before its motion was due."""
    onsets = []
    for track in tracks:
        arr = np.array([p for p in track if p[0] >= hold_s - 0.5])
        if len(arr) < 10:
            msg = f"too few tracked poses around the start ({len(arr)}) to fit an onset"
            raise ValueError(msg)
        onsets.append(_onset(arr[:, 0], arr[:, 1], accel_m_s2, speed_m_s) - hold_s)
    skew = abs(onsets[1] - onsets[0])
    return StartSkew((onsets[0], onsets[1]), skew, speed_m_s, skew * speed_m_s)


def start_skew(scenario: Scenario, seed: int, speed_m_s: float = 0.1, hold_s: float = 1.0) -> StartSkew:
    """Both robots, side by side and 1 m apart, drive 0.4 m straight ahead on one schedule start (the part away)
    in the simulated cell of `seed`; each one's onset is fitted to the tracker's poses of it."""
    part = PartGeometry.from_spec(scenario.part)
    starts = ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    sim = simulated_cell(scenario, part, seed, run_generators([seed, 0, 23]), (AWAY_M, AWAY_M, 0.0), starts)
    world = sim.world
    loop = Lockstep(scenario, world, sim.tracker, sim.delay)
    loop.run_for(0.5)
    accel = scenario.control.accel_m_s2
    length = 0.4
    move_s = length / speed_m_s + speed_m_s / accel
    t0 = world.t_ns
    schedules = skew_schedules(scenario, starts, t0, speed_m_s, hold_s, length)
    seen: tuple[list[tuple[float, float]], ...] = ([], [])
    end = t0 + round((hold_s + 0.5 * move_s) * NS)
    while world.t_ns < end:
        loop.tick(schedules)
        t = world.t_ns
        for j, rid in enumerate(scenario.robot_ids):
            est = loop.estimator.newest_pose(rid, t)
            if est is not None:
                seen[j].append(((t - t0) / NS, est[0]))
    return skew_from_tracks(seen, accel, speed_m_s, hold_s)
