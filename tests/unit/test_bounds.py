"""Reachable-set bounds: the printed equations reproduce the paper where they can; the corrected ones hold."""

from __future__ import annotations

import math

import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.bounds import reachable_box, switching_cycles
from planner.errors import BoundsError
from planner.primitives import scenario_primitive
from planner.robustness import rollout_nominal
from tandem.config.scenario_file import load_scenario
from tests.conftest import SCENARIO


def test_printed_eq14_reproduces_table_ii_for_plus_y() -> None:
    """docs/physics.md §4.1: with E_θ = 0.08 rad Eq. 14 gives Table II's ±8.67° for +Y exactly (to its rounding)."""
    s = load_scenario(SCENARIO, (f"errors.E_theta_deg={math.degrees(0.08)}",))
    part, prim = scenario_primitive(s, "y+")
    box = reachable_box(s, part, prim, 1.0, "printed")
    assert math.degrees(box.theta[1]) == pytest.approx(8.67, abs=0.005)
    assert box.theta[0] == -box.theta[1]


def test_printed_eq14_for_plus_x_gives_7_6_not_table_ii(scenario: Scenario) -> None:
    """docs/physics.md §4.2: +X with d_s = 0.8 m yields 7.60° (E_θ = 0.08 rad) or 8.01° (5°), not Table II's 8.40°."""
    s = load_scenario(SCENARIO, (f"errors.E_theta_deg={math.degrees(0.08)}",))
    part, prim = scenario_primitive(s, "x+")
    assert math.degrees(reachable_box(s, part, prim, 1.0, "printed").theta[1]) == pytest.approx(7.60, abs=0.005)
    part, prim = scenario_primitive(scenario, "x+")
    assert math.degrees(reachable_box(scenario, part, prim, 1.0, "printed").theta[1]) == pytest.approx(8.01, abs=0.005)


def test_printed_eq13_is_d_plus_minus_e_d(scenario: Scenario, part: PartGeometry) -> None:
    _, prim = scenario_primitive(scenario, "x+")
    box = reachable_box(scenario, part, prim, 1.0, "printed")
    assert box.x == pytest.approx((0.96, 1.04))


def test_switching_cycle_ceiling_has_the_right_units(scenario: Scenario) -> None:
    """Printed ⌈E_d d/(4 E_d v)⌉ = ⌈d/4v⌉ = ⌈2.5⌉ at d = 1 m; corrected ⌈2 E_v d/(4 E_d v)⌉ = ⌈1.25⌉."""
    _, prim = scenario_primitive(scenario, "x+")
    assert switching_cycles(scenario, prim, 1.0, "printed") == 3
    assert switching_cycles(scenario, prim, 1.0, "corrected") == 2
    assert switching_cycles(scenario, prim, 0.5, "corrected") == 1


def test_translation_bounds_grow_with_distance_and_stay_symmetric_in_theta(
    scenario: Scenario, part: PartGeometry
) -> None:
    for name in ("x+", "y+", "x-", "y-"):
        _, prim = scenario_primitive(scenario, name)
        short = reachable_box(scenario, part, prim, 0.2, "corrected")
        long = reachable_box(scenario, part, prim, 1.0, "corrected")
        assert long.y[1] - long.y[0] >= short.y[1] - short.y[0] - 1e-12
        assert long.x[1] - long.x[0] >= short.x[1] - short.x[0] - 1e-12
        assert long.theta == (-long.theta[1], long.theta[1])


def test_corrected_rotation_box_holds_the_nominal_rotation(scenario: Scenario, part: PartGeometry) -> None:
    """The kinematic sweep contains the nominal rollout; the printed Eq. 16 does not (docs/physics.md §4.1)."""
    for name in ("theta+", "theta-"):
        _, prim = scenario_primitive(scenario, name)
        nominal = rollout_nominal(scenario, name, 0.5)
        corrected = reachable_box(scenario, part, prim, 0.5, "corrected")
        printed = reachable_box(scenario, part, prim, 0.5, "printed")
        theta = nominal.final[2]
        assert corrected.theta[0] <= theta <= corrected.theta[1]
        assert corrected.x[0] <= nominal.final[0] <= corrected.x[1]
        assert corrected.y[0] <= nominal.final[1] <= corrected.y[1]
        assert not printed.theta[0] <= theta <= printed.theta[1]


def test_corrected_rotation_bound_needs_parallel_facing_edges() -> None:
    s = load_scenario(SCENARIO, ("primitives[4].robot2.vertex=5", "primitives[4].robot2.s_m=0.5"))
    part, prim = scenario_primitive(s, "theta+")
    with pytest.raises(BoundsError, match="parallel and facing"):
        reachable_box(s, part, prim, 0.3, "corrected")
