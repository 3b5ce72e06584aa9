"""The MuJoCo model of `crosscheck`: the part's outline in convex pieces, and one push against known mechanics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from crosscheck.mjcf import ModelSettings, PushSetup, convex_pieces, push_model
from geometry.part import PartGeometry
from messages.scenario import PartSpec


def _l_part() -> PartGeometry:
    verts = ((0.0, 1.0), (0.4, 1.0), (0.4, 0.4), (1.0, 0.4), (1.0, 0.0), (0.0, 0.0))
    return PartGeometry.from_spec(PartSpec(vertices_m=verts, mass_kg=2.5, com_m=(0.3875, 0.3875)))


def test_the_l_is_cut_into_two_convex_pieces_that_tile_it() -> None:
    part = _l_part()
    pieces = convex_pieces(part.vertices)
    assert len(pieces) == 2
    polygons = [Polygon(p) for p in pieces]
    for p in polygons:
        assert p.convex_hull.area == pytest.approx(p.area, rel=1e-9)
    assert sum(p.area for p in polygons) == pytest.approx(part.area_m2, rel=1e-9)


def test_a_convex_part_stays_whole() -> None:
    square = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    (piece,) = convex_pieces(square)
    assert Polygon(piece).area == pytest.approx(1.0)


def test_a_straight_push_ends_where_the_robots_stop_plus_the_coast() -> None:
    """One robot-pair push at 0.3 m/s for 0.3 m: the part coasts v² / (2 μ_s g) = 5.7 cm after the robots stop."""
    from crosscheck.engine import RobotPaths, run_push

    part = _l_part()
    r = 0.15
    # Both robots behind the left edge (x = −0.3875 in the body frame), pushing +x.
    starts = np.array([[-0.3875 - r, 0.2], [-0.3875 - r, -0.3]])
    paths = RobotPaths(times_s=np.array([0.0, 1.0]), centres=np.stack([starts, starts + np.array([0.3, 0.0])]))
    supports = np.array([[0.05, 0.95], [0.95, 0.05], [0.05, 0.05]]) - 0.3875
    setup = PushSetup(part_pose=np.zeros(3), supports_body=supports, mu_s=0.08, mu_c=0.6, robot_starts=starts)
    assert "<freejoint" not in push_model(part, r, 9.81, setup, ModelSettings())
    push = run_push(part, r, 9.81, setup, paths)
    assert push.rested
    assert push.release_pose[0] == pytest.approx(0.3, abs=2e-3)
    assert push.final_pose[0] - push.release_pose[0] == pytest.approx(0.3**2 / (2 * 0.08 * 9.81), rel=0.05)
    assert abs(push.final_pose[1]) < 1e-4
    assert abs(math.degrees(push.final_pose[2])) < 0.01
