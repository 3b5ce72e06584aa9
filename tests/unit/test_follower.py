"""The point-offset feedback-linearised follower on a simulated unicycle."""

from __future__ import annotations

import math

import pytest

from executor.follower import FollowerGains, follow
from executor.trajectory import Reference, reference
from messages.control import Schedule, Segment, SegmentKind

GAINS = FollowerGains(gain_per_s=2.0, offset_m=0.1, wheel_base_m=0.235, wheel_speed_max_m_s=0.5, push_speed_max_m_s=0.2)


def simulate(
    ref_at: object,
    x: float,
    y: float,
    psi: float,
    seconds: float,
    dt: float = 0.01,
    bias: tuple[float, float] = (0.0, 0.0),
    gains: FollowerGains = GAINS,
) -> list[tuple[float, float, float, float]]:
    """Unicycle driven by the follower; returns (t, x, y, ψ) samples."""
    out = []
    t = 0.0
    while t < seconds:
        ref = ref_at(t)  # type: ignore[operator]
        cmd = follow(x, y, psi, ref, gains)
        v = 0.5 * (cmd.left_m_s + cmd.right_m_s)
        om = (cmd.right_m_s - cmd.left_m_s) / gains.wheel_base_m
        x += (v * math.cos(psi) + bias[0]) * dt
        y += (v * math.sin(psi) + bias[1]) * dt
        psi += om * dt
        t += dt
        out.append((t, x, y, psi))
    return out


def line(t: float, v: float = 0.1) -> Reference:
    return Reference(v * t, 0.0, v, 0.0, 0.0, 0.0, False, 0, True, False)


def circle(t: float, radius: float = 0.5, v: float = 0.1) -> Reference:
    a = v * t / radius
    return Reference(
        radius * math.sin(a),
        radius * (1 - math.cos(a)),
        v * math.cos(a),
        v * math.sin(a),
        a,
        v / radius,
        False,
        0,
        False,
        False,
    )


def point_error(sample: tuple[float, float, float, float], ref: Reference) -> float:
    _t, x, y, psi = sample
    return math.hypot(
        x + 0.1 * math.cos(psi) - ref.x_m - 0.1 * math.cos(ref.facing_rad),
        y + 0.1 * math.sin(psi) - ref.y_m - 0.1 * math.sin(ref.facing_rad),
    )


def test_converges_onto_a_straight_line_from_an_offset_start() -> None:
    run = simulate(line, x=-0.1, y=0.08, psi=0.4, seconds=12.0)
    errors = [point_error(s, line(s[0])) for s in run]
    assert errors[0] > 0.05
    # ė = −k e: after 6 time constants (3 s) the error is e^-6 of the start, i.e. well under a millimetre.
    assert max(errors[len(errors) // 2 :]) < 1e-3
    assert abs(run[-1][3]) < 0.01  # the heading aligns with the path (internal dynamics, time constant ℓ/v)


def test_converges_onto_a_circle() -> None:
    run = simulate(circle, x=0.05, y=-0.05, psi=-0.3, seconds=20.0)
    errors = [point_error(s, circle(s[0])) for s in run]
    assert max(errors[-500:]) < 1e-3


def test_steady_error_under_a_constant_velocity_bias_is_bias_over_k() -> None:
    """docs/physics.md §6.1: a constant disturbance δv leaves |e| ≈ δv / k."""
    bias = (0.0, 0.01)
    run = simulate(line, x=0.0, y=0.0, psi=0.0, seconds=15.0, bias=bias)
    steady = [point_error(s, line(s[0])) for s in run[-300:]]
    assert sum(steady) / len(steady) == pytest.approx(0.01 / GAINS.gain_per_s, rel=0.05)


def test_wheel_saturation_keeps_the_commanded_curvature() -> None:
    far = Reference(1.0, 1.0, 0.3, 0.3, math.pi / 4, 0.0, False, 0, False, False)
    free = FollowerGains(2.0, 0.1, 0.235, 1e9, 1e9)
    capped = FollowerGains(2.0, 0.1, 0.235, 0.2, 1e9)
    a = follow(0.0, 0.0, 0.0, far, free)
    b = follow(0.0, 0.0, 0.0, far, capped)
    assert not a.wheel_saturated
    assert b.wheel_saturated
    assert max(abs(b.left_m_s), abs(b.right_m_s)) == pytest.approx(0.2, rel=1e-12)
    assert b.omega_rad_s / b.v_m_s == pytest.approx(a.omega_rad_s / a.v_m_s, rel=1e-12)


def test_push_speed_cap_applies_only_while_pushing() -> None:
    gains = FollowerGains(2.0, 0.1, 0.235, 0.5, 0.1085)
    pushing = Reference(0.2, 0.0, 0.1, 0.0, 0.0, 0.0, False, 0, True, False)
    moving = Reference(0.2, 0.0, 0.1, 0.0, 0.0, 0.0, False, 0, False, False)
    assert follow(0.0, 0.0, 0.0, pushing, gains).speed_limited
    assert abs(follow(0.0, 0.0, 0.0, pushing, gains).v_m_s) == pytest.approx(0.1085)
    assert not follow(0.0, 0.0, 0.0, moving, gains).speed_limited


def test_backing_off_is_stable() -> None:
    """Driving backwards the controlled point is taken behind the axle, so the heading stays put."""

    def back(t: float) -> Reference:
        return Reference(-0.05 * t, 0.0, -0.05, 0.0, 0.0, 0.0, True, 0, False, False)

    run = simulate(back, x=0.0, y=0.02, psi=0.1, seconds=8.0)
    assert abs(run[-1][2]) < 0.005
    assert abs(run[-1][3]) < 0.02
    assert run[-1][1] == pytest.approx(-0.4, abs=0.01)


def _turn_schedule(kind: SegmentKind, start: float, end: float, duration: float) -> Schedule:
    seg = Segment(kind, 0.0, duration, 1.0, 2.0, heading_rad=end, start_angle_rad=start)
    return Schedule("r1", "x+", 0.0, 0, (seg,))


def test_a_turn_segment_turns_the_robot_in_place() -> None:
    sched = _turn_schedule(SegmentKind.TURN, 0.0, math.pi - 1e-3, duration=math.pi / 0.6)
    run = simulate(lambda t: reference(sched, round(t * 1e9)), x=1.0, y=2.0, psi=0.0, seconds=8.0)
    drift = max(math.hypot(x - 1.0, y - 2.0) for _t, x, y, _p in run)
    assert drift < 0.01
    assert abs(run[-1][3] - math.pi) < math.radians(2.0)


def test_a_hold_whose_heading_jumps_turns_the_robot_in_place() -> None:
    # The point-offset law on a half-turned hold would drive the robot 2ℓ away to its offset point; a stationary
    # reference is regulated at the centre instead.
    sched = _turn_schedule(SegmentKind.HOLD, 0.0, math.pi - 1e-3, duration=8.0)
    run = simulate(lambda t: reference(sched, round(t * 1e9)), x=1.0, y=2.0, psi=0.0, seconds=8.0)
    drift = max(math.hypot(x - 1.0, y - 2.0) for _t, x, y, _p in run)
    assert drift < 0.01
    assert abs(run[-1][3] - math.pi) < math.radians(2.0)


def test_a_hold_with_the_robot_displaced_along_its_heading_brings_it_back() -> None:
    sched = _turn_schedule(SegmentKind.HOLD, 0.0, 0.0, duration=8.0)
    run = simulate(lambda t: reference(sched, round(t * 1e9)), x=1.05, y=2.0, psi=0.0, seconds=8.0)
    assert math.hypot(run[-1][1] - 1.0, run[-1][2] - 2.0) < 0.002


def test_a_half_turn_under_a_velocity_error_keeps_the_centre_within_two_cm() -> None:
    # E_v = 1 cm/s sideways for the whole 5.2 s turn; what is lateral to the heading is not corrected in place
    # (a unicycle cannot), but the turning heading sweeps most of it back.
    duration = math.pi / 0.6
    sched = _turn_schedule(SegmentKind.TURN, 0.0, math.pi - 1e-3, duration=duration)
    run = simulate(
        lambda t: reference(sched, round(t * 1e9)), x=1.0, y=2.0, psi=0.0, seconds=duration, bias=(0.0, 0.01)
    )
    drift = max(math.hypot(x - 1.0, y - 2.0) for _t, x, y, _p in run)
    assert drift < 0.02
