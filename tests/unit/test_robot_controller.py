"""The per-robot controller's stops: what stops the base, and what clears each stop."""

from __future__ import annotations

import dataclasses

import pytest

from estimator.body_filter import BodyEstimate
from executor.follower import FollowerGains
from executor.robot_controller import RobotController
from geometry.units import NS
from messages.control import Schedule, Segment, SegmentKind
from messages.runtime import BaseState
from messages.stop_reason import StopReason

GAINS = FollowerGains(gain_per_s=2.0, offset_m=0.1, wheel_base_m=0.235, wheel_speed_max_m_s=0.5, push_speed_max_m_s=0.2)
# Drive 1 m along +x at 0.1 m/s from t0 = 1 s.
LINE = Schedule(
    "r1",
    "x+",
    1.0,
    NS,
    (Segment(SegmentKind.LINE, 0.0, 10.5, 0.0, 0.0, heading_rad=0.0, length_m=1.0, speed_m_s=0.1, accel_m_s2=0.2),),
)


def at(x: float, t_ns: int, stale: bool = False) -> BodyEstimate:
    return BodyEstimate("r1", t_ns, x, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, stale, 1)


@pytest.fixture
def ctl() -> RobotController:
    c = RobotController("r1", GAINS)
    c.set_schedule(LINE)
    return c


def test_following_a_line_drives_both_wheels_forward(ctl: RobotController) -> None:
    out = ctl.tick(at(0.0, 3 * NS), 3 * NS)
    assert out.state is BaseState.FOLLOWING
    assert out.command.left_m_s > 0.05
    assert out.command.right_m_s == pytest.approx(out.command.left_m_s, abs=1e-9)


def test_stale_tracking_stops_until_a_fresh_pose_comes(ctl: RobotController) -> None:
    stopped = ctl.tick(at(0.0, 3 * NS, stale=True), 3 * NS)
    assert (stopped.command.left_m_s, stopped.command.right_m_s) == (0.0, 0.0)
    assert stopped.reason == "stale tracking"
    assert [e.kind for e in stopped.events] == ["stale", "stop"]
    assert ctl.tick(None, 3 * NS).reason == "stale tracking"
    resumed = ctl.tick(at(0.2, 4 * NS), 4 * NS)
    assert resumed.state is BaseState.FOLLOWING
    assert [e.kind for e in resumed.events] == ["resume"]


def test_an_estop_is_latched_until_reset(ctl: RobotController) -> None:
    ctl.latch_stop("e-stop from cli: operator")
    for k in range(3, 6):
        out = ctl.tick(at(0.0, k * NS), k * NS)
        assert out.state is BaseState.STOPPED
        assert out.command.left_m_s == 0.0
    ctl.set_schedule(LINE)  # a new schedule does not clear an e-stop
    assert ctl.tick(at(0.0, 6 * NS), 6 * NS).state is BaseState.STOPPED
    ctl.reset()
    assert ctl.tick(at(0.0, 6 * NS), 6 * NS).state is BaseState.FOLLOWING


def test_losing_the_partner_during_a_primitive_is_a_team_stop(ctl: RobotController) -> None:
    ctl.partner(False, 5 * NS)
    out = ctl.tick(at(0.4, 5 * NS), 5 * NS)
    assert out.state is BaseState.STOPPED
    assert out.reason == "partner robot lost during a primitive"
    ctl.partner(True, 6 * NS)
    assert ctl.tick(at(0.4, 6 * NS), 6 * NS).state is BaseState.STOPPED, "latched for this schedule"
    ctl.set_schedule(LINE)
    assert ctl.tick(at(0.0, 6 * NS), 6 * NS).state is BaseState.FOLLOWING


def test_losing_the_partner_between_primitives_only_matters_when_the_next_starts(ctl: RobotController) -> None:
    ctl.partner(False, 20 * NS)  # after the schedule's end
    assert ctl.tick(at(1.0, 20 * NS), 20 * NS).state is BaseState.IDLE
    ctl.set_schedule(LINE)
    assert ctl.tick(at(0.0, 2 * NS), 2 * NS).state is BaseState.STOPPED


def test_the_final_point_is_held_briefly_then_the_base_rests(ctl: RobotController) -> None:
    end = LINE.t0_ns + round(LINE.duration_s * NS)
    held = ctl.tick(at(0.95, end + NS // 10), end + NS // 10)
    assert held.state is BaseState.FOLLOWING
    assert held.command.left_m_s > 0.0, "servoing back onto the final point"
    rest = ctl.tick(at(0.95, end + NS), end + NS)
    assert rest.state is BaseState.IDLE
    assert (rest.command.left_m_s, rest.command.right_m_s) == (0.0, 0.0)


def test_every_stop_is_a_stop_reason(ctl: RobotController) -> None:
    assert ctl.tick(at(0.0, 3 * NS, stale=True), 3 * NS).reason is StopReason.STALE_TRACKING
    assert ctl.tick(at(0.0, 3 * NS), 3 * NS).reason is StopReason.NONE
    ctl.partner(False, 4 * NS)
    assert ctl.tick(at(0.3, 4 * NS), 4 * NS).reason is StopReason.PARTNER_LOST


def test_an_imposed_team_stop_holds_exactly_while_imposed(ctl: RobotController) -> None:
    # Replay's view: the partner's liveliness is not re-executed, the recorded team stop is an input.
    moving = ctl.tick(at(0.0, 3 * NS), 3 * NS)
    assert moving.command.left_m_s > 0.05
    ctl.impose_team_stop(True)
    held = ctl.tick(at(0.0, 3 * NS), 3 * NS)
    assert (held.state, held.reason) == (BaseState.STOPPED, StopReason.PARTNER_LOST)
    assert (held.command.left_m_s, held.command.right_m_s) == (0.0, 0.0)
    ctl.impose_team_stop(False)
    assert ctl.tick(at(0.0, 3 * NS), 3 * NS).command == moving.command


def test_a_calibrated_wheel_is_told_its_speed_over_its_scale() -> None:
    plain = RobotController("r1", GAINS)
    scaled = RobotController("r1", dataclasses.replace(GAINS, left_scale=1.04, right_scale=0.97))
    for c in (plain, scaled):
        c.set_schedule(LINE)
    a = plain.tick(at(0.1, 3 * NS), 3 * NS).command
    b = scaled.tick(at(0.1, 3 * NS), 3 * NS).command
    assert a.left_m_s > 0.05
    assert b.left_m_s == pytest.approx(a.left_m_s / 1.04, rel=1e-12)
    assert b.right_m_s == pytest.approx(a.right_m_s / 0.97, rel=1e-12)


def test_a_calibrated_latency_follows_the_reference_of_now_from_the_pose_moved_on() -> None:
    tau = 0.05
    late = RobotController("r1", dataclasses.replace(GAINS, latency_s=tau))
    late.set_schedule(LINE)
    first = late.tick(at(0.1, 3 * NS), 3 * NS).command  # no command before: nothing to move the pose on by
    now = RobotController("r1", GAINS)
    now.set_schedule(LINE)
    assert first.left_m_s == pytest.approx(
        now.tick(at(0.1, round((3 + tau) * NS)), round((3 + tau) * NS)).command.left_m_s
    )
    # The second tick predicts the pose over τ with the first command's motion (straight ahead here).
    t2 = round(3.04 * NS)
    second = late.tick(at(0.1, t2), t2).command
    v = 0.5 * (first.left_m_s + first.right_m_s)
    ref = RobotController("r1", GAINS)
    ref.set_schedule(LINE)
    expect = ref.tick(at(0.1 + v * tau, t2 + round(tau * NS)), t2 + round(tau * NS)).command
    assert second.left_m_s == pytest.approx(expect.left_m_s, abs=1e-6)
    assert second.right_m_s == pytest.approx(expect.right_m_s, abs=1e-6)
