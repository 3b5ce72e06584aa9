"""Polygon mass properties, validity checks, closest points and disk casting."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.part import PartGeometry
from geometry.polygon import (
    cast_disk,
    centroid,
    closest_boundary_points,
    contains_point,
    edge_frames,
    self_intersection,
    signed_area,
)

L_SHAPE = np.array([[0.0, 1.0], [0.4, 1.0], [0.4, 0.4], [1.0, 0.4], [1.0, 0.0], [0.0, 0.0]])


def test_l_shape_mass_properties_match_physics_notes(part: PartGeometry) -> None:
    """docs/physics.md §1.2: area 0.64 m², COM (0.3875, 0.3875), ρ_g = 0.3954 m, circumradius 0.7248 m."""
    assert signed_area(L_SHAPE) == pytest.approx(-0.64, abs=1e-12)  # clockwise
    np.testing.assert_allclose(centroid(L_SHAPE), (0.3875, 0.3875), atol=1e-12)
    assert part.radius_of_gyration_m == pytest.approx(0.3954, abs=5e-5)
    assert part.circumradius_m == pytest.approx(0.7248, abs=5e-5)


def test_inward_normals_of_a_clockwise_polygon_point_inside() -> None:
    """docs/physics.md §1.2 edge table: n_in = (e_y, −e_x)."""
    e = edge_frames(L_SHAPE)
    expected = [(0, -1), (-1, 0), (0, -1), (-1, 0), (0, 1), (1, 0)]
    np.testing.assert_allclose(e.inward_normal, expected, atol=1e-12)
    np.testing.assert_allclose(e.length, [0.4, 0.6, 0.6, 0.4, 1.0, 1.0], atol=1e-12)
    for k in range(6):
        mid = e.start[k] + 0.5 * e.length[k] * e.direction[k]
        assert contains_point(L_SHAPE, mid + 1e-3 * e.inward_normal[k])


def test_self_intersection_finds_crossing_edges_and_repeated_vertices() -> None:
    assert self_intersection(L_SHAPE) is None
    bowtie = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    assert self_intersection(bowtie) == (0, 2)
    repeated = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert self_intersection(repeated) == (1, 1)


def test_closest_points_report_edge_arc_and_inside() -> None:
    verts = L_SHAPE[None]
    query = np.array([[[-0.15, 0.9], [0.7, 0.7], [0.5, 0.15]]])
    cp = closest_boundary_points(verts, query)
    np.testing.assert_allclose(cp.distance[0], [0.15, 0.3, 0.15], atol=1e-12)
    # (0.7, 0.7) is 0.3 m from both inner edges 1 and 2: the tie goes to the lower index.
    assert cp.edge[0].tolist() == [5, 1, 4]
    np.testing.assert_allclose(cp.arc[0], [0.9, 0.3, 0.5], atol=1e-12)
    assert cp.inside[0].tolist() == [False, False, True]


def test_cast_disk_stops_the_disk_tangent_to_the_part() -> None:
    verts = L_SHAPE[None]
    start = np.array([[-1.0, 0.9]])
    travel = cast_disk(verts, start, np.array([[1.0, 0.0]]), 0.15)
    assert travel[0] == pytest.approx(1.0 - 0.15, abs=1e-12)
    # Aimed past the part: never touches.
    miss = cast_disk(verts, np.array([[-1.0, 2.0]]), np.array([[1.0, 0.0]]), 0.15)
    assert np.isinf(miss[0])
    # Grazing a corner: the vertex circle is hit first.
    corner = cast_disk(verts, np.array([[-1.0, 1.1]]), np.array([[1.0, 0.0]]), 0.15)
    assert corner[0] == pytest.approx(1.0 - np.sqrt(0.15**2 - 0.1**2), abs=1e-12)
