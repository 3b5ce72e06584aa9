"""A calibration drive on the simulated cell: one base through the pattern, the tracker watching.

The base drives open-loop (its wheel commands quantised as its driver puts them on the wire, sent at the
control rate) in a world whose part is out of reach, with this run's `[sim_cell]` errors; the tracker reports
its marker, each pose stamped with the time it arrives. Deterministic in the seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.registry import DEFAULT_PROTOCOL, base_class
from estimator.base_calibration import HOME, Recording, Segment, home_segments
from geometry.part import PartGeometry
from geometry.se2 import mean_pose
from geometry.units import NS
from messages.keys import PART_BODY
from messages.scenario import Scenario
from sim_backend.cell import AWAY_M, simulated_cell
from sim_backend.cell_errors import CellErrors, run_generators


@dataclass(frozen=True)
class SimDrive:
    """A drive and the truth it was drawn from.

    Attributes:
        recording: commands sent and poses received.
        truth: the run's cell errors.
        tracker_bias: the tracker's constant error of this body (δx, δy [m; world], δθ [rad]).
        mean_delay_s: how late the poses arrived after they were taken, on average (the latency, the jitter, and
            frames held back behind a late one) [s].
        farthest_m: how far the axle centre got from its start [m].
    """

    recording: Recording
    truth: CellErrors
    tracker_bias: tuple[float, float, float]
    mean_delay_s: float
    farthest_m: float

    def truth_parameters(self, j: int) -> dict[str, float]:
        """What a perfect fit of robot j would find, by `PARAMETERS` name: its errors, the tracker's constant
        heading error of it inside the marker's heading (they are one to the fit), and the frames' mean delay."""
        b = self.truth.bases[j]
        return {
            "left_scale": b.left_scale,
            "right_scale": b.right_scale,
            "wheel_base_m": b.wheel_base_m,
            "marker_x_m": b.marker[0],
            "marker_y_m": b.marker[1],
            "marker_theta_rad": b.marker[2] + self.tracker_bias[2],
            "latency_s": self.mean_delay_s,
        }


def drive_pattern(scenario: Scenario, robot: str, pattern: Sequence[Segment], seed: int) -> SimDrive:
    """Drive `robot` through `pattern` from the origin, heading +x, and record it."""
    j = scenario.robot_ids.index(robot)
    part = PartGeometry.from_spec(scenario.part)
    robots = [(AWAY_M, AWAY_M, 0.0), (-AWAY_M, AWAY_M, 0.0)]
    robots[j] = (0.0, 0.0, 0.0)
    sim = simulated_cell(
        scenario, part, seed, run_generators([seed, 0, 13]), (AWAY_M, -AWAY_M, 0.0), (robots[0], robots[1])
    )
    world, tracker, delay, errors = sim.world, sim.tracker, sim.delay, sim.errors
    quantize = base_class(DEFAULT_PROTOCOL).quantize
    period = 1.0 / scenario.control.rate_hz
    substeps = max(1, round(scenario.tracker.rate_hz / scenario.control.rate_hz))
    dt_sub = period / substeps
    sent_t: list[float] = []
    sent: list[tuple[float, float]] = []
    arrived: list[float] = []
    poses: list[tuple[float, float, float]] = []
    late_ns = 0
    farthest = 0.0
    frames = 0

    def hold(segment: Segment) -> None:
        nonlocal late_ns, farthest, frames
        left, right = quantize(segment.left_m_s, segment.right_m_s)
        for _ in range(max(1, round(segment.duration_s / period))):
            sent_t.append(world.t_ns / NS)
            sent.append((left, right))
            world.command(j, left, right)
            world.solve(period)
            for _ in range(substeps):
                world.advance(dt_sub)
                me = world.robots[j]
                farthest = max(farthest, math.hypot(me.x_m, me.y_m))
                at = delay.delivery_ns(world.t_ns)
                late_ns += at - world.t_ns
                frames += 1
                for name, x, y, th in tracker.samples(world.truth()):
                    if name == robot:
                        arrived.append(at / NS)
                        poses.append((x, y, th))

    for segment in pattern:
        if segment is not HOME:
            hold(segment)
            continue
        # Home from what has arrived by now (a real drive knows no more).
        now_s = world.t_ns / NS
        seen = [p for t, p in zip(arrived, poses, strict=True) if t <= now_s]
        if seen:
            for seg in home_segments(seen[-1], seen[0], scenario.base.wheel_base_m):
                hold(seg)
    hold(Segment(0.0, 0.0, period, "stop"))
    order = np.argsort(np.array(arrived), kind="stable")
    rec = Recording(
        command_t_s=np.array(sent_t),
        commands=np.array(sent),
        pose_t_s=np.array(arrived)[order],
        poses=np.array(poses)[order],
    )
    return SimDrive(rec, errors, tracker.biases[robot], late_ns / frames / NS, farthest)


@dataclass(frozen=True)
class PartSighting:
    """The part held at a known pose on the simulated cell, as the tracker saw it.

    Attributes:
        sensed: the mean of the tracker's poses of the part's marker (x, y [m], θ [rad; circular mean]).
        frames: poses averaged.
        truth: the marker pose a perfect measurement finds in the drawing frame: the cell's part marker with the
            tracker's constant error of the part added (the two are one to any measurement from poses).
    """

    sensed: tuple[float, float, float]
    frames: int
    truth: tuple[float, float, float]


def sight_part(scenario: Scenario, at: Sequence[float], seed: int, seconds: float = 2.0) -> PartSighting:
    """Hold the part at `at` (world) for `seconds` on the simulated cell of `seed`, robots away, and average."""
    part = PartGeometry.from_spec(scenario.part)
    pose = (float(at[0]), float(at[1]), float(at[2]))
    robots = ((AWAY_M, AWAY_M, 0.0), (-AWAY_M, AWAY_M, 0.0))
    sim = simulated_cell(scenario, part, seed, run_generators([seed, 0, 19]), pose, robots)
    world, tracker, errors = sim.world, sim.tracker, sim.errors
    seen = [
        (x, y, th)
        for _ in range(max(1, round(seconds * scenario.tracker.rate_hz)))
        for name, x, y, th in tracker.samples(world.truth())
        if name == PART_BODY
    ]
    if not seen:
        msg = "the tracker reported no pose of the part"
        raise RuntimeError(msg)
    n = len(seen)
    sensed = mean_pose(np.array(seen))
    bx, by, bth = tracker.biases[PART_BODY]
    # The tracker's world-frame position error, seen from the part's frame at `at`, joins the marker's offset.
    cp, sp = math.cos(pose[2]), math.sin(pose[2])
    mx, my, mth = errors.part_marker
    truth = (mx + cp * bx + sp * by, my - sp * bx + cp * by, mth + bth)
    return PartSighting(sensed, n, truth)
