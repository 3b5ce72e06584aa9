"""The primitive sequencer: one common push start, pushes where Table I says, transitions clear of the part."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from executor.errors import PlanningError
from executor.profile import Trapezoid
from executor.sequencer import plan_primitive, sample_path
from executor.trajectory import reference, segment_end
from geometry.part import PartGeometry
from geometry.polygon import closest_boundary_points
from geometry.se2 import transform_points
from geometry.units import NS
from messages.control import SegmentKind
from messages.scenario import Scenario
from planner.primitives import scenario_primitive

STILL = (SegmentKind.HOLD, SegmentKind.TURN)


def parked(radius: float, a1: float, a2: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    return (
        (radius * math.cos(a1), radius * math.sin(a1), a1 + math.pi),
        (radius * math.cos(a2), radius * math.sin(a2), a2 + math.pi),
    )


@pytest.mark.parametrize("name", ["x+", "y+", "x-", "y-", "theta+", "theta-"])
@pytest.mark.parametrize("angles", [(2.0, -2.5), (0.3, 0.6), (-1.0, 2.9)])
def test_plans_share_the_push_start_and_keep_clear_of_the_part(
    scenario: Scenario, part: PartGeometry, name: str, angles: tuple[float, float]
) -> None:
    _, prim = scenario_primitive(scenario, name)
    sensed = (0.05, -0.03, 0.04)
    radius = part.circumradius_m + scenario.robot.radius_m + scenario.control.clearance_margin_m
    plan = plan_primitive(scenario, part, prim, 0.3, sensed, parked(radius, *angles), t_now_ns=7 * NS)
    s1, s2 = plan.schedules
    assert s1.t0_ns == s2.t0_ns == 7 * NS
    push1 = next(seg for seg in s1.segments if seg.push)
    push2 = next(seg for seg in s2.segments if seg.push)
    assert push1.start_s == push2.start_s == pytest.approx(plan.push_start_s)
    verts = transform_points(np.array([sensed]), part.vertices[None])
    for j, sched in enumerate(plan.schedules):
        push_idx = next(i for i, seg in enumerate(sched.segments) if seg.push)
        # Transition: every point keeps the disk clear of the part (at least δ_a / 2).
        pts = sample_path(sched.segments[:push_idx])
        cp = closest_boundary_points(verts, pts[None])
        assert np.min(cp.distance[0]) >= scenario.robot.radius_m + 0.5 * scenario.control.approach_gap_m - 1e-9
        assert not np.any(cp.inside[0])
        # The push runs along Table I's heading from the approach pose, for δ_a/cos φ + d.
        seg = sched.segments[push_idx]
        assert (seg.x_m, seg.y_m) == pytest.approx(plan.approach[j])
        assert seg.heading_rad == pytest.approx(plan.headings[j])
        cos_phi = math.cos(scenario.primitive(name).robots[j].phi_rad)
        assert seg.length_m == pytest.approx(scenario.control.approach_gap_m / cos_phi + 0.3)
        # Segments are contiguous in time and space.
        for a, b in zip(sched.segments, sched.segments[1:], strict=False):
            assert b.start_s == pytest.approx(a.start_s + a.duration_s)
            if a.kind not in STILL and b.kind not in STILL:
                assert segment_end(a)[:2] == pytest.approx((b.x_m, b.y_m), abs=1e-9) or b.kind is SegmentKind.ARC


def test_reference_follows_the_push_profile(scenario: Scenario, part: PartGeometry) -> None:
    _, prim = scenario_primitive(scenario, "x+")
    radius = part.circumradius_m + scenario.robot.radius_m + scenario.control.clearance_margin_m
    plan = plan_primitive(scenario, part, prim, 0.5, (0.0, 0.0, 0.0), parked(radius, 2.5, -2.5), 0)
    sched = plan.schedules[0]
    push = next(seg for seg in sched.segments if seg.push)
    profile = Trapezoid(push.length_m, push.speed_m_s, push.accel_m_s2)
    mid = push.start_s + 0.5 * push.duration_s
    ref = reference(sched, round(mid * NS))
    assert ref.push
    assert math.hypot(ref.vx_m_s, ref.vy_m_s) == pytest.approx(profile.at(0.5 * push.duration_s)[1])
    assert reference(sched, round((sched.duration_s + 1) * NS)).done


def test_a_nonpositive_push_distance_is_refused(scenario: Scenario, part: PartGeometry) -> None:
    _, prim = scenario_primitive(scenario, "x+")
    with pytest.raises(PlanningError, match="must be > 0"):
        plan_primitive(scenario, part, prim, 0.0, (0.0, 0.0, 0.0), parked(1.0, 0.0, 3.0), 0)


def test_trapezoid_and_triangle_profiles() -> None:
    t = Trapezoid(1.0, 0.1, 0.05)
    assert t.duration_s == pytest.approx(2 * 2.0 + 0.8 / 0.1)
    assert t.at(t.duration_s) == (1.0, 0.0)
    short = Trapezoid(0.05, 0.1, 0.05)
    assert short.peak_m_s == pytest.approx(math.sqrt(0.05 * 0.05))
    assert short.at(0.5 * short.duration_s)[0] == pytest.approx(0.025)


@pytest.mark.parametrize("ratio", [0.5, 0.0])
def test_unequal_speeds_meet_the_part_together_and_push_for_one_time(
    scenario: Scenario, part: PartGeometry, ratio: float
) -> None:
    """A rotation whose second robot drives at `ratio` of the first one's speed (0: a pivot that holds)."""
    spec = scenario.primitive("theta+")
    fast, slow = spec.robots
    slow = dataclasses.replace(slow, v_m_s=fast.v_m_s * ratio)
    unequal = dataclasses.replace(scenario, primitives=(dataclasses.replace(spec, robots=(fast, slow)),))
    _, prim = scenario_primitive(unequal, "theta+")
    radius = part.circumradius_m + scenario.robot.radius_m + scenario.control.clearance_margin_m
    d = 0.2
    plan = plan_primitive(unequal, part, prim, d, (0.0, 0.0, 0.0), parked(radius, 2.0, -2.5), 0)
    gaps = [scenario.control.approach_gap_m / math.cos(r.phi_rad) for r in (fast, slow)]
    closing = [[seg for seg in s.segments if seg.push] for s in plan.schedules]
    for j, pushes in enumerate(closing):
        # First the approach gap, at the faster speed, from the common push start.
        assert pushes[0].start_s == pytest.approx(plan.push_start_s)
        assert pushes[0].length_m == pytest.approx(gaps[j])
        assert pushes[0].speed_m_s == pytest.approx(fast.v_m_s)
    # Then the push after contact: robot j covers d v_j / v over one common time; a pivot's robot holds.
    contact = max(p[0].start_s + p[0].duration_s for p in closing)
    first = closing[0][1]
    assert first.start_s == pytest.approx(contact)
    assert first.length_m == pytest.approx(d)
    if ratio > 0.0:
        second = closing[1][1]
        assert second.start_s == pytest.approx(contact)
        assert second.length_m == pytest.approx(d * ratio)
        assert second.duration_s == pytest.approx(first.duration_s)
    else:
        assert len(closing[1]) == 1
        held = next(seg for seg in plan.schedules[1].segments if seg.start_s >= contact - 1e-9)
        assert held.kind is SegmentKind.HOLD
        assert held.start_s + held.duration_s == pytest.approx(first.start_s + first.duration_s)
    assert plan.push_end_s == pytest.approx(first.start_s + first.duration_s)
