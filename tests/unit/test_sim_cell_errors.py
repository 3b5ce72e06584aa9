"""The simulated cell's hardware errors (`[sim_cell]`): each one does to the world what the real one does."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.keys import PART_BODY
from sim_backend.cell_errors import BaseErrors, CellErrors, cell_generator, marker_pose
from sim_backend.tracker import FrameDelay, SimTracker
from sim_backend.world import SimWorld
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import resolve_scenario

# A cell without noise (no velocity error, no tracker error) and wheels that reach their command at once, so what
# is left is the error under test.
EXACT = ("errors.E_v_m_s=0", "errors.E_t_m=0", "errors.E_theta_deg=0", "base.wheel_accel_max_m_s2=100")


def test_wheels_run_off_their_command_and_the_encoders_do_not_see_it() -> None:
    sc = load_scenario(resolve_scenario("l_shape"), EXACT)
    part = PartGeometry.from_spec(sc.part)
    nominal = CellErrors.nominal(sc)
    odd = BaseErrors(left_scale=1.03, right_scale=0.98, wheel_base_m=0.25, marker=(0.0, 0.0, 0.0), clock_offset_s=0.0)
    errors = dataclasses.replace(nominal, bases=(odd, nominal.bases[1]))
    far = ((5.0, 5.0, 0.0), (-5.0, -5.0, 0.0))
    world = SimWorld(sc, part, np.random.default_rng(1), (0.0, 0.0, 0.0), far, cell_errors=errors)
    dt, steps = 0.04, 250
    for _ in range(steps):
        world.command(0, 0.1, 0.1)
        world.command(1, 0.1, 0.1)
        world.solve(dt)
        world.advance(dt)
    # The wheels ramp within the first step, which moves at half the speed: as if they had run dt/2 less.
    t = dt * steps - 0.5 * dt
    r1, r2 = world.robots
    spin = (0.1 * 0.98 - 0.1 * 1.03) / 0.25  # rad/s: the right wheel is slower, the base turns clockwise
    speed = 0.5 * (0.1 * 1.03 + 0.1 * 0.98)
    assert r1.psi_rad == pytest.approx(spin * t, rel=1e-9)
    chord = 2.0 * speed / spin * math.sin(0.5 * spin * t)
    assert math.hypot(r1.x_m - 5.0, r1.y_m - 5.0) == pytest.approx(abs(chord), rel=1e-9)
    assert world.encoder_speeds(0) == pytest.approx((0.1, 0.1), rel=1e-12)
    # The nominal base goes straight at its command.
    assert (r2.x_m, r2.y_m, r2.psi_rad) == pytest.approx((-5.0 + 0.1 * t, -5.0, 0.0), abs=1e-12)


def test_the_tracker_reports_where_the_marker_is() -> None:
    sc = load_scenario(resolve_scenario("l_shape"), EXACT)
    marker = (0.03, -0.02, math.radians(4.0))
    tracker = SimTracker(sc.tracker, sc.errors, sc.bodies, np.random.default_rng(2), {"r1": marker})
    truth = {PART_BODY: (1.0, 2.0, 0.3), "r1": (0.5, -0.5, 1.2), "r2": (2.0, 0.0, -2.0)}
    seen = {name: (x, y, th) for name, x, y, th in tracker.samples(truth)}
    assert seen[PART_BODY] == pytest.approx(truth[PART_BODY], abs=1e-12)
    assert seen["r2"] == pytest.approx(truth["r2"], abs=1e-12)
    x, y, th = truth["r1"]
    expect = (
        x + math.cos(th) * 0.03 + math.sin(th) * 0.02,
        y + math.sin(th) * 0.03 - math.cos(th) * 0.02,
        th + marker[2],
    )
    assert seen["r1"] == pytest.approx(expect, abs=1e-12)
    assert marker_pose(truth["r1"], marker) == pytest.approx(expect, abs=1e-12)


def test_frames_arrive_late_unevenly_and_in_order() -> None:
    delay = FrameDelay(0.04, 0.02, np.random.default_rng(3))
    captured = [k * 10_000_000 for k in range(2000)]
    delivered = [delay.delivery_ns(t) for t in captured]
    late = np.array(delivered) - np.array(captured)
    assert all(b >= a for a, b in itertools.pairwise(delivered)), "a frame overtook an earlier one"
    assert late.min() >= 40_000_000
    assert late.max() <= 60_000_000
    assert np.ptp(late) > 15_000_000, "no jitter to speak of"
    assert FrameDelay(0.0, 0.0, np.random.default_rng(3)).delivery_ns(123) == 123


def test_each_run_draws_its_errors_within_the_bounds_and_the_default_cell_is_nominal() -> None:
    plain = load_scenario(resolve_scenario("assembly"))
    assert CellErrors.draw(plain, np.random.default_rng(0)) == CellErrors.nominal(plain)
    sc = load_scenario(
        resolve_scenario("assembly"),
        (
            "sim_cell.wheel_scale_max=0.03",
            "sim_cell.wheel_base_error_max=0.05",
            "sim_cell.marker_offset_max_m=0.04",
            "sim_cell.marker_heading_max_deg=3",
            "sim_cell.part_marker_offset_max_m=0.02",
            "sim_cell.latency_max_s=0.06",
            "sim_cell.jitter_s=0.01",
            "sim_cell.clock_offset_max_s=0.5",
        ),
    )
    runs = [CellErrors.draw(sc, cell_generator(seed)) for seed in range(100)]
    scales = np.array([[b.left_scale, b.right_scale] for e in runs for b in e.bases])
    bases = np.array([b.wheel_base_m for e in runs for b in e.bases]) / sc.base.wheel_base_m
    offsets = np.array([math.hypot(*b.marker[:2]) for e in runs for b in e.bases])
    headings = np.array([abs(b.marker[2]) for e in runs for b in e.bases])
    latencies = np.array([e.latency_s for e in runs])
    clocks = np.array([abs(b.clock_offset_s) for e in runs for b in e.bases])
    for values, lo, hi in (
        (scales, 0.97, 1.03),
        (bases, 0.95, 1.05),
        (offsets, 0.0, 0.04),
        (headings, 0.0, math.radians(3.0)),
        (latencies, 0.0, 0.06),
        (clocks, 0.0, 0.5),
    ):
        assert values.min() >= lo
        assert values.max() <= hi
        assert values.max() - values.min() > 0.8 * (hi - lo), "the draws do not spread over their bounds"
    assert len({e.bases[0].left_scale for e in runs}) == 100, "cells share their errors"
    assert all(math.hypot(*e.part_marker[:2]) <= 0.02 for e in runs)
