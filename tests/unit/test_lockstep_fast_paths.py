"""The lockstep loop's fast paths reproduce the previous implementations (tests/unit/lockstep_reference.py) bit
for bit: body filter, tracker, schedule reference, follower, trapezoid and the simulated world's step."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import numpy as np
import pytest

from estimator.body_filter import BodyFilter, FilterLimits
from estimator.cell_estimator import CellEstimator
from executor.follower import follow
from executor.profile import Trapezoid, trapezoid_at
from executor.robot_controller import RobotController, follower_gains
from executor.sequencer import plan_primitive
from executor.trajectory import Reference, reference, reference_values
from geometry.part import PartGeometry
from geometry.units import NS
from messages.control import Schedule, Segment, SegmentKind
from messages.keys import DEFAULT_ROBOT_IDS, body_names
from messages.scenario import Scenario
from planner.primitives import scenario_primitive
from sim_backend.tracker import SimTracker
from sim_backend.world import SimWorld
from tandem.lockstep.simulation import parking_poses
from tests.unit.lockstep_reference import (
    ReferenceBodyFilter,
    ReferenceSimTracker,
    ReferenceWorld,
    follow_original,
    reference_original,
    trapezoid_at_original,
    trapezoid_shape_original,
)

BODIES = body_names(DEFAULT_ROBOT_IDS)


def _bits(v: Any) -> Any:
    """A value with every float replaced by its bytes: equality then also tells −0.0 from 0.0 and NaN from NaN."""
    if isinstance(v, float):
        return struct.pack("<d", v)
    if isinstance(v, tuple | list):
        return tuple(_bits(x) for x in v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return (type(v).__name__, *(_bits(getattr(v, f.name)) for f in dataclasses.fields(v)))
    return v


LIMITS = [
    FilterLimits(
        max_speed_m_s=1.0, max_spin_rad_s=4.0, position_noise_m=0.02, angle_noise_rad=0.087, stale_after_s=0.2
    ),
    # A short history (trimmed every sample), a long velocity window and a quick recovery.
    FilterLimits(
        max_speed_m_s=0.5,
        max_spin_rad_s=2.0,
        position_noise_m=0.005,
        angle_noise_rad=0.02,
        stale_after_s=0.05,
        velocity_window_s=0.5,
        history_s=0.3,
        recover_after=2,
    ),
    # No history at all: every sample expires at once.
    FilterLimits(
        max_speed_m_s=1.0,
        max_spin_rad_s=4.0,
        position_noise_m=0.02,
        angle_noise_rad=0.087,
        stale_after_s=0.2,
        history_s=-1.0,
    ),
]


def _samples(rng: np.random.Generator, n: int) -> list[tuple[int, float, float, float]]:
    """A body's tracker samples with every kind of trouble: jitter, jumps, teleports, repeats, old and bad ones."""
    out = []
    t, x, y, th = 0, 0.0, 0.0, 3.0
    teleport = 0
    for _ in range(n):
        kind = rng.random()
        if kind < 0.03:
            dt = 0  # a repeated time stamp
        elif kind < 0.05:
            dt = -int(rng.integers(1, 30_000_000))  # an old sample
        elif kind < 0.07:
            dt = int(rng.integers(50_000_000, 900_000_000))  # a gap
        else:
            dt = 10_000_000
        t += dt
        x += float(rng.normal(0.0, 0.002))
        y += float(rng.normal(0.0, 0.002))
        th += float(rng.normal(0.02, 0.01))  # spins across ±π
        sx, sy, sth = x, y, math.remainder(th, 2.0 * math.pi)
        if teleport == 0 and rng.random() < 0.01:
            teleport = int(rng.integers(1, 9))  # a run of consistent outliers, sometimes long enough to re-acquire
            x += 0.5
        if teleport:
            teleport -= 1
        elif rng.random() < 0.02:
            sx += 0.3  # a lone outlier
        if rng.random() < 0.01:
            sx = math.nan if rng.random() < 0.5 else math.inf
        out.append((t, sx, sy, sth))
    return out


def _compare_filters(new: BodyFilter, ref: ReferenceBodyFilter, rng: np.random.Generator, t_ns: int) -> None:
    for q in (t_ns, t_ns + int(rng.integers(-50_000_000, 400_000_000))):
        est = new.estimate(q)
        assert _bits(est) == _bits(ref.estimate(q))
        pose = new.newest_pose(q)
        assert _bits(pose) == _bits(None if est is None else (est.x_m, est.y_m, est.theta_rad, est.stale))
        for window in (0.001, 0.1, 0.5, 3.0):
            assert _bits(new.sense(q, window)) == _bits(ref.sense(q, window))


@pytest.mark.parametrize("limits", LIMITS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_body_filter_reproduces_the_deque_filter(limits: FilterLimits, seed: int) -> None:
    rng = np.random.default_rng(seed)
    new, ref = BodyFilter("r1", limits), ReferenceBodyFilter("r1", limits)
    for k, (t, x, y, th) in enumerate(_samples(rng, 3000)):
        assert new.update(t, x, y, th) == ref.update(t, x, y, th)
        assert new.outliers == ref.outliers
        if k % 7 == 0:
            _compare_filters(new, ref, rng, t)


def test_a_reacquisition_out_of_time_order_is_handled_as_before() -> None:
    # Rejected samples newer than the last good one but out of order among themselves, and consistent (the same
    # place): the restart leaves a history whose times are not sorted, which the fast windows must not assume.
    limits = dataclasses.replace(LIMITS[0], recover_after=5)
    new, ref = BodyFilter("part", limits), ReferenceBodyFilter("part", limits)
    ms = 1_000_000
    samples = [(k * 10 * ms, 0.001 * k, 0.0, 0.0) for k in range(40)]
    samples += [(t * ms, 1.0, 1.0, 0.0) for t in (450, 420, 430, 440, 445)]
    samples += [(t * ms, 1.0, 1.0, 0.0) for t in (460, 470, 480, 400, 490)]
    for t, x, y, th in samples:
        assert new.update(t, x, y, th) == ref.update(t, x, y, th)
        for q in (t, t + 30 * ms):
            assert _bits(new.estimate(q)) == _bits(ref.estimate(q))
            for window in (0.02, 0.05, 1.0):
                assert _bits(new.sense(q, window)) == _bits(ref.sense(q, window))
    assert not new._ordered  # the case under test did occur


def test_cell_estimator_update_is_update_samples(scenario: Scenario) -> None:
    rng = np.random.default_rng(4)
    tracker = SimTracker(scenario.tracker, scenario.errors, BODIES, rng)
    a, b = CellEstimator(BODIES, LIMITS[0]), CellEstimator(BODIES, LIMITS[0])
    truth = {"part": (0.0, 0.0, 3.1), "r1": (1.0, 0.0, 0.0), "r2": (-1.0, 0.0, -3.1)}
    for k in range(200):
        frame = tracker.capture(k * 10_000_000, truth)
        bodies = [(p.name, p.x_m, p.y_m, p.theta_rad) for p in frame.bodies]
        assert a.update(frame) == b.update_samples(frame.t_ns, bodies)
    for name in BODIES:
        assert _bits(a.estimate(name, 2 * NS)) == _bits(b.estimate(name, 2 * NS))


@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_tracker_reproduces_the_numpy_draws(scenario: Scenario, dropout: float) -> None:
    spec = dataclasses.replace(scenario.tracker, dropout_probability=dropout)
    new = SimTracker(spec, scenario.errors, BODIES, np.random.default_rng(9))
    fast = SimTracker(spec, scenario.errors, BODIES, np.random.default_rng(9))
    ref = ReferenceSimTracker(spec, scenario.errors, BODIES, np.random.default_rng(9))
    assert new.biases == ref.biases
    rng = np.random.default_rng(1)
    # Past the first block of draws (4096 rows), so the refill is exercised.
    for k in range(3000):
        truth = {n: (float(rng.normal()), float(rng.normal()), float(rng.uniform(-4, 4))) for n in BODIES}
        expected = ref.capture(k, truth)
        assert _bits(new.capture(k, truth)) == _bits(expected)
        assert _bits(tuple(fast.samples(truth))) == _bits(tuple(dataclasses.astuple(b) for b in expected.bodies))
        assert fast.seq == expected.seq


def _schedules(scenario: Scenario, part: PartGeometry) -> list[Schedule]:
    out: list[Schedule] = []
    for name in ("x+", "theta-", "y-"):
        try:
            _, prim = scenario_primitive(scenario, name)
        except (KeyError, ValueError):
            continue
        robots = parking_poses(scenario, part, prim, np.random.default_rng(len(out)))
        plan = plan_primitive(scenario, part, prim, 0.6, (0.1, -0.2, 0.3), robots, 5 * NS)
        out.extend(plan.schedules)
    return out


def _synthetic_schedule(rng: np.random.Generator) -> Schedule:
    """Every segment kind (arcs too, which the planner's primitives do not use), either way, with any flags."""
    segments = []
    t = float(rng.uniform(0.0, 1.0))
    for _ in range(8):
        kind = SegmentKind(rng.choice([k.value for k in SegmentKind]))
        length = float(rng.uniform(0.0, 1.0)) if kind in (SegmentKind.LINE, SegmentKind.ARC) else 0.0
        speed, accel = float(rng.uniform(0.05, 0.4)), float(rng.uniform(0.05, 1.0))
        if kind in (SegmentKind.LINE, SegmentKind.ARC):
            duration = Trapezoid(length, speed, accel).duration_s
        else:
            duration = float(rng.choice([0.0, float(rng.uniform(0.1, 2.0))]))
        x, y, heading, start_angle = (float(v) for v in rng.uniform(-3.0, 3.0, 4))
        segments.append(
            Segment(
                kind=kind,
                start_s=t,
                duration_s=duration,
                x_m=x,
                y_m=y,
                heading_rad=heading,
                length_m=length,
                radius_m=float(rng.uniform(0.2, 2.0)) if kind is SegmentKind.ARC else 0.0,
                start_angle_rad=start_angle,
                turn=int(rng.choice([-1, 1])),
                speed_m_s=speed,
                accel_m_s2=accel,
                reverse=bool(rng.random() < 0.4),
                push=bool(rng.random() < 0.4),
            )
        )
        t += duration
    return Schedule("r1", "synthetic", 0.5, int(rng.integers(0, 10 * NS)), tuple(segments))


def test_reference_values_reproduce_the_reference(scenario: Scenario, part: PartGeometry) -> None:
    schedules = _schedules(scenario, part)
    assert schedules
    rng = np.random.default_rng(12)
    schedules += [_synthetic_schedule(rng) for _ in range(30)]
    for sched in schedules:
        end = sched.t0_ns + round(sched.duration_s * NS)
        times = np.linspace(sched.t0_ns - NS, end + NS, 4000).astype(np.int64).tolist()
        # Every segment boundary exactly, and a nanosecond either side.
        for seg in sched.segments:
            for s in (seg.start_s, seg.start_s + seg.duration_s):
                times += [sched.t0_ns + round(s * NS) + d for d in (-1, 0, 1)]
        for t in times:
            expected = reference_original(sched, t)
            assert _bits(reference_values(sched, t)) == _bits(dataclasses.astuple(expected))
            assert _bits(reference(sched, t)) == _bits(expected)


def test_trapezoid_at_reproduces_the_properties() -> None:
    rng = np.random.default_rng(5)
    cases = [(0.0, 0.1, 0.05), (0.05, 0.1, 0.05), (1.0, 0.1, 0.05), (1.0, 0.0, 0.05), (2.0, 0.3, 1.0)]
    for _ in range(300):
        length, speed, accel = rng.uniform(0.0, 2.0, 3).tolist()
        cases.append((length, speed, accel))
    for length, speed, accel in cases:
        p = Trapezoid(length, speed, accel)
        assert _bits((p.peak_m_s, p.ramp_s, p.duration_s)) == _bits(trapezoid_shape_original(p))
        ts = [0.0, -0.0, -1.0, p.ramp_s if p.peak_m_s > 0 else 0.0, p.duration_s, p.duration_s - p.ramp_s]
        ts += rng.uniform(-0.5, p.duration_s + 0.5, 50).tolist()
        for t in ts:
            assert _bits(trapezoid_at(length, speed, accel, t)) == _bits(trapezoid_at_original(p, t))
            assert _bits(p.at(t)) == _bits(trapezoid_at_original(p, t))


def test_follow_reproduces_the_follower(scenario: Scenario, part: PartGeometry) -> None:
    gains = follower_gains(scenario)
    rng = np.random.default_rng(6)
    refs: list[Reference] = []
    for sched in _schedules(scenario, part):
        end = sched.t0_ns + round(sched.duration_s * NS)
        refs += [reference(sched, t) for t in np.linspace(sched.t0_ns - NS, end + NS, 300).astype(np.int64).tolist()]
    # And random references: moving ones on arcs (turning facing), reversing, pushing beyond the speed cap.
    for _ in range(2000):
        x, y, vx, vy, facing, rate = (float(v) for v in rng.normal(0.0, 1.0, 6))
        if rng.random() < 0.2:
            vx = vy = 0.0
        refs.append(Reference(x, y, vx, vy, facing, rate, bool(rng.random() < 0.3), 0, bool(rng.random() < 0.5), False))
    for ref in refs:
        for _ in range(3):
            x = ref.x_m + float(rng.normal(0.0, 0.05))
            y = ref.y_m + float(rng.normal(0.0, 0.05))
            psi = ref.facing_rad + float(rng.normal(0.0, 0.5))
            assert _bits(follow(x, y, psi, ref, gains)) == _bits(follow_original(x, y, psi, ref, gains))


def test_controller_tick_is_tick_pose(scenario: Scenario, part: PartGeometry) -> None:
    gains = follower_gains(scenario)
    sched = _schedules(scenario, part)[0]
    a, b = RobotController("r1", gains), RobotController("r1", gains)
    a.set_schedule(sched)
    b.set_schedule(sched)
    f = BodyFilter("r1", LIMITS[0])
    rng = np.random.default_rng(8)
    end = sched.t0_ns + round(sched.duration_s * NS)
    for t in range(sched.t0_ns - NS, end + NS, 40_000_000):
        ref = reference(sched, t)
        if rng.random() > 0.05:  # a few stale ticks
            f.update(t, ref.x_m + float(rng.normal(0.0, 0.01)), ref.y_m, ref.facing_rad)
        out = a.tick(f.estimate(t), t)
        left, right, state, reason, events = b.tick_pose(f.newest_pose(t), t)
        assert _bits((out.command.left_m_s, out.command.right_m_s, out.state, out.reason, out.events)) == _bits(
            (left, right, state, reason, events)
        )


def _world_pair(scenario: Scenario, part: PartGeometry, seed: int) -> tuple[SimWorld, ReferenceWorld]:
    gap = part.circumradius_m + scenario.robot.radius_m
    rng = np.random.default_rng(seed)
    robots = tuple((gap * math.cos(a), gap * math.sin(a), a + math.pi) for a in rng.uniform(-math.pi, math.pi, 2))
    poses = (robots[0], robots[1])
    worlds = [
        cls(scenario, part, np.random.default_rng(seed + 100), (0.0, 0.0, 0.2), poses)
        for cls in (SimWorld, ReferenceWorld)
    ]
    return worlds[0], worlds[1]  # type: ignore[return-value]


def _world_bits(w: SimWorld) -> Any:
    robots = [dataclasses.astuple(r) for r in w.robots]
    state = None if w.state is None else (w.state.chosen.tobytes(), w.state.twist.tobytes(), w.state.complete)
    log = (w.log.steps, w.log.enumerations, w.log.no_solution_steps, w.log.max_force_N, sorted(w.log.modes.items()))
    return _bits(
        (robots, w.part_pose, w.t_ns, state, log, w.wheel_clips, w.gaps(), w.contact_normals(), w.contact_tangentials())
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_world_step_reproduces_the_numpy_glue(scenario: Scenario, part: PartGeometry, seed: int) -> None:
    new, ref = _world_pair(scenario, part, seed)
    rng = np.random.default_rng(seed)
    for k in range(250):
        for j in range(2):
            # Forward into the part mostly, with turns, reversals and commands beyond the wheel limit.
            left, right = (float(v) for v in rng.normal(0.15, 0.25, 2))
            new.command(j, left, right)
            ref.command(j, left, right)
        dt = 0.04 if k % 10 else float(rng.uniform(0.005, 0.05))
        new.solve(dt)
        ref.solve(dt)
        assert _world_bits(new) == _world_bits(ref)
        for _ in range(4):
            new.advance(dt / 4)
            ref.advance(dt / 4)
        assert _world_bits(new) == _world_bits(ref)
    assert new.log.steps > 0
    assert new.log.modes  # contact was made
