"""The tracker's heading bias, learned from aligning pushes (estimator.heading_bias), and the physics behind it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from estimator.heading_bias import HeadingBias
from executor.sequencer import plan_primitive
from geometry.part import PartGeometry
from geometry.se2 import Pose
from geometry.units import NS
from planner.primitives import scenario_primitive
from sim_backend.tracker import SimTracker
from sim_backend.world import SimWorld
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import resolve_scenario
from tandem.lockstep.simulation import Lockstep, parking_poses

E_THETA = math.radians(5.0)


def test_no_estimate_before_enough_pushes_then_the_median() -> None:
    bias = HeadingBias(E_THETA, min_pushes=2)
    assert bias.observe("x+", (0.0, 0.0, 0.0), (0.1, 0.0, math.radians(3.0))) == pytest.approx(math.radians(3.0))
    assert bias.estimate_rad("x+") == 0.0
    assert bias.placement("x+", (1.0, 2.0, 0.5)) == (1.0, 2.0, 0.5)
    bias.observe("x+", (0.0, 0.0, 0.2), (0.0, 0.0, 0.2 + math.radians(2.0)))
    bias.observe("x+", (0.0, 0.0, -0.1), (0.0, 0.0, -0.1 + math.radians(9.0)))  # an outlier the median outvotes
    assert bias.estimate_rad("x+") == pytest.approx(math.radians(3.0))
    x, y, th = bias.placement("x+", (1.0, 2.0, 0.5))
    assert (x, y) == (1.0, 2.0)
    assert th == pytest.approx(0.5 - math.radians(3.0))


def test_each_primitive_has_its_own_estimate_and_borrows_the_pooled_one_until_then() -> None:
    bias = HeadingBias(E_THETA, min_pushes=2)
    for m in (3.0, 3.2, 2.8):
        bias.observe("x+", (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(m)))
    bias.observe("y+", (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(1.0)))
    # y+ has one of its own: it borrows the median of all four (3.0, 3.2, 2.8, 1.0 -> 2.9).
    assert math.degrees(bias.estimate_rad("y+")) == pytest.approx(2.9)
    bias.observe("y+", (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(1.4)))
    assert math.degrees(bias.estimate_rad("y+")) == pytest.approx(1.2)
    assert math.degrees(bias.estimate_rad("x+")) == pytest.approx(3.0)
    assert bias.count == 5


def test_a_turn_beyond_twice_the_bound_is_not_a_bias_and_the_estimate_stays_within_the_bound() -> None:
    bias = HeadingBias(E_THETA, min_pushes=1)
    assert bias.observe("x+", (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(10.5))) is None
    assert bias.rejected == 1
    assert bias.estimate_rad("x+") == 0.0
    bias.observe("x+", (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(8.0)))
    assert bias.estimate_rad("x+") == pytest.approx(E_THETA)  # 8° measured, E_θ = 5° at most
    # Angles wrap: placed for 179°, sensed at -178° is +3°.
    wrapped = HeadingBias(E_THETA, min_pushes=1)
    wrapped.observe("x+", (0.0, 0.0, math.radians(179.0)), (0.0, 0.0, math.radians(-178.0)))
    assert wrapped.estimate_rad("x+") == pytest.approx(math.radians(3.0))


def test_min_pushes_zero_never_corrects() -> None:
    bias = HeadingBias(E_THETA, min_pushes=0)
    for _ in range(5):
        bias.observe("x+", (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(3.0)))
    assert bias.estimate_rad("x+") == 0.0


def _push(loop: Lockstep, part: PartGeometry, name: str, placed_for: Pose) -> None:
    scenario = loop.scenario
    _, prim = scenario_primitive(scenario, name)
    t = loop.world.t_ns
    robots = [loop.estimator.estimate(r, t) for r in scenario.robot_ids]
    assert robots[0] is not None
    assert robots[1] is not None
    poses = ((robots[0].x_m, robots[0].y_m, robots[0].theta_rad), (robots[1].x_m, robots[1].y_m, robots[1].theta_rad))
    plan = plan_primitive(scenario, part, prim, 0.3, placed_for, poses, t)
    end = plan.schedules[0].t0_ns + round(max(s.duration_s for s in plan.schedules) * NS)
    while loop.world.t_ns < end + round(0.3 * NS):
        loop.tick(plan.schedules)


def _sense(loop: Lockstep) -> Pose:
    window = loop.scenario.control.sense_window_s
    loop.run_for(window + 0.1)
    est = loop.estimator.sense("part", loop.world.t_ns, window)
    assert est is not None
    return est.x_m, est.y_m, est.theta_rad


def test_a_biased_tracker_turns_every_translation_by_its_bias_until_the_robots_are_placed_for_it() -> None:
    """The mechanism the estimator rests on: robots placed in a frame turned by the bias align the part's edge
    with their line, so each x+ turns the part by the bias; placed for the sensed heading less the bias, no
    more. Bias only (no jitter), so the figures are the mechanics'."""
    sc = load_scenario(resolve_scenario("l_shape"))
    sc = dataclasses.replace(sc, tracker=dataclasses.replace(sc.tracker, bias_fraction=1.0))
    part = PartGeometry.from_spec(sc.part)
    _, prim = scenario_primitive(sc, "x+")
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([3, 0]).spawn(3)]
    world = SimWorld(sc, part, rngs[0], (0.0, 0.0, 0.0), parking_poses(sc, part, prim, rngs[2]))
    tracker = SimTracker(sc.tracker, sc.errors, sc.bodies, rngs[1])
    b = math.radians(3.0)
    # The part reads 3° off, the robots true: the one input this test is about, set where the tracker keeps it.
    tracker._bias = {n: (0.0, 0.0, b if n == "part" else 0.0) for n in sc.bodies}
    loop = Lockstep(sc, world, tracker)
    bias = HeadingBias(sc.errors.E_theta_rad, min_pushes=2)
    turns = []
    for _ in range(3):
        before = _sense(loop)
        placed = bias.placement("x+", before)
        _push(loop, part, "x+", placed)
        after = _sense(loop)
        bias.observe("x+", placed, after)
        turns.append(after[2] - before[2])
    assert math.degrees(turns[0]) == pytest.approx(3.0, abs=1.0)
    assert math.degrees(turns[1]) == pytest.approx(3.0, abs=1.0)
    assert math.degrees(bias.estimate_rad("x+")) == pytest.approx(3.0, abs=1.0)
    assert abs(math.degrees(turns[2])) < 0.6, f"placed for the bias, x+ still turned {math.degrees(turns[2]):+.2f}°"
