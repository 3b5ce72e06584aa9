"""The compiled contact geometry and problem assembly equal the numpy reference bit for bit."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from numba import njit

from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.se2 import transform_points
from sim_backend.mechanics.contact_problem import (
    ContactGeometry,
    build_problem,
    build_problem_reference,
    contact_geometry,
    contact_geometry_reference,
)

RADIUS = 0.17


def _same_bits(a: Any, b: Any, name: str) -> None:
    """Equal shape, dtype and bytes: stricter than np.array_equal (the sign of a zero counts, NaN equals NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, name
    assert a.dtype == b.dtype, name
    assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), name


def _assert_same(x: object, y: object) -> None:
    assert dataclasses.is_dataclass(x)
    for f in dataclasses.fields(x):
        vx, vy = getattr(x, f.name), getattr(y, f.name)
        if isinstance(vx, float):
            assert vx == vy, f.name
        else:
            _same_bits(vx, vy, f.name)


def _hard_centres(rng: np.random.Generator, world_vertices: F64, B: int) -> F64:
    """Robot centres `(B, 2, 2)`: around and inside the part, on its vertices, on its edges, on edge bisectors."""
    n = world_vertices.shape[1]
    lo = world_vertices.min(axis=1) - 0.4
    hi = world_vertices.max(axis=1) + 0.4
    centres = lo[:, None, :] + rng.random((B, 2, 2)) * (hi - lo)[:, None, :]
    kind = rng.integers(0, 5, size=(B, 2))
    b_idx = np.arange(B)[:, None]
    k = rng.integers(0, n, size=(B, 2))
    a = world_vertices[b_idx, k]
    nxt = world_vertices[b_idx, (k + 1) % n]
    t = rng.random((B, 2, 1))
    on_vertex = a
    on_edge = a + t * (nxt - a)
    midpoint = 0.5 * (a + nxt)
    # Off a vertex along the bisector of its two edges' outward normals: the two edges tie exactly or nearly.
    prev = world_vertices[b_idx, (k - 1) % n]
    bis = (a - prev) / np.linalg.norm(a - prev, axis=-1, keepdims=True) - (nxt - a) / np.linalg.norm(
        nxt - a, axis=-1, keepdims=True
    )
    off_corner = a + 0.05 * bis
    for code, pts in ((1, on_vertex), (2, on_edge), (3, midpoint), (4, off_corner)):
        centres = np.where((kind == code)[..., None], pts, centres)
    return np.asarray(centres, dtype=np.float64)


def _poses(rng: np.random.Generator, B: int) -> F64:
    pose = np.column_stack((rng.uniform(-2, 2, B), rng.uniform(-2, 2, B), rng.uniform(-4, 4, B)))
    # Exact zeros (and −0.0) make the rotation's −sin a −0.0 and exercise the signs of zero products.
    pose[: B // 4] = 0.0
    pose[B // 4 : B // 3, 2] = -0.0
    pose[B // 3 : B // 2, 2] = rng.choice([0.5 * np.pi, np.pi, -np.pi, 1.5 * np.pi], size=B // 2 - B // 3)
    return pose


def _random_polygon(rng: np.random.Generator, n: int) -> F64:
    """A clockwise star-shaped polygon about the origin."""
    ang = -np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
    r = rng.uniform(0.2, 0.8, n)
    return np.column_stack((r * np.cos(ang), r * np.sin(ang)))


def _cases(part: PartGeometry) -> list[tuple[F64, F64, F64]]:
    """(poses, vertices `(n, 2)` or `(B, n, 2)`, centres) sets."""
    rng = np.random.default_rng(20240611)
    out = []
    for B in (1, 7, 1000):
        pose = _poses(rng, B)
        verts = part.vertices
        world = transform_points(pose, np.broadcast_to(verts, (B, *verts.shape)))
        out.append((pose, verts, _hard_centres(rng, world, B)))
    for n in (3, 5, 9):
        B = 300
        pose = _poses(rng, B)
        verts_b = np.stack([_random_polygon(rng, n) for _ in range(B)])
        world = transform_points(pose, verts_b)
        out.append((pose, verts_b, _hard_centres(rng, world, B)))
    # The axis-aligned square with integer coordinates: exact ties, exact zero distances, exact crossings.
    square = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
    grid = np.array([[x, y] for x in np.arange(-2.0, 2.5, 0.5) for y in np.arange(-2.0, 2.5, 0.5)])
    pairs = np.stack([grid, grid[::-1]], axis=1)
    out.append((np.zeros((len(pairs), 3)), square, pairs))
    return out


def test_contact_geometry_is_bit_identical_to_numpy(part: PartGeometry) -> None:
    for pose, verts, centres in _cases(part):
        ref = contact_geometry_reference(pose, verts, centres, RADIUS)
        got = contact_geometry(pose, verts, centres, RADIUS)
        _assert_same(ref, got)


def test_the_hard_cases_occur(part: PartGeometry) -> None:
    # Guard of the test above: it does see centres inside the part, exact contacts and two-edge ties.
    inside = zero = tie = 0
    for pose, verts, centres in _cases(part):
        g = contact_geometry_reference(pose, verts, centres, RADIUS)
        inside += int(np.sum(g.centre_inside))
        zero += int(np.sum(g.gap == -RADIUS))
        tie += int(np.sum(g.arc == 0.0))
    assert inside > 100
    assert zero > 50
    assert tie > 50


@pytest.mark.parametrize("with_dt", [True, False])
@pytest.mark.parametrize("with_spins", [True, False])
def test_build_problem_is_bit_identical_to_numpy(part: PartGeometry, with_dt: bool, with_spins: bool) -> None:
    rng = np.random.default_rng(7)
    for pose, verts, centres in _cases(part):
        B = pose.shape[0]
        geometry = contact_geometry_reference(pose, verts, centres, RADIUS)
        vel = rng.standard_normal((B, 2, 2)) * 0.2
        vel[: B // 5] = 0.0
        supports = rng.uniform(-0.3, 0.3, (B, 3, 2))
        friction = rng.uniform(1.0, 5.0, (B, 3))
        mu_c = np.asarray(rng.uniform(0.1, 0.6, B), dtype=np.float64)
        spins = rng.standard_normal((B, 2)) if with_spins else None
        kwargs: dict[str, Any] = {
            "contact_gap_m": 0.002,
            "smoothing": 0.01,
            "length_scale_m": 0.6,
            "dt_s": 0.04 if with_dt else None,
            "robot_spins": spins,
            "robot_radius_m": RADIUS,
        }
        ref = build_problem_reference(pose, geometry, vel, supports, friction, mu_c, **kwargs)
        got = build_problem(pose, geometry, vel, supports, friction, mu_c, **kwargs)
        _assert_same(ref, got)


def test_broadcast_inputs_are_accepted(part: PartGeometry) -> None:
    # numpy broadcasts a single sample's supports or centres over the batch; the kernels see full arrays.
    rng = np.random.default_rng(3)
    B = 5
    pose = _poses(rng, B)
    centres = rng.uniform(-1, 1, (1, 2, 2))
    ref_g = contact_geometry_reference(pose, part.vertices, np.broadcast_to(centres, (B, 2, 2)), RADIUS)
    got_g = contact_geometry(pose, part.vertices[None], centres, RADIUS)
    _assert_same(ref_g, got_g)
    supports = rng.uniform(-0.3, 0.3, (1, 3, 2))
    args = (pose, ref_g, np.zeros((B, 2, 2)))
    kwargs: dict[str, Any] = {"contact_gap_m": 0.002, "smoothing": 0.01, "length_scale_m": 0.6, "dt_s": 0.04}
    ref = build_problem_reference(*args, np.broadcast_to(supports, (B, 3, 2)), np.ones((B, 3)), np.ones(B), **kwargs)
    got = build_problem(*args, supports, np.ones((B, 3)), np.ones(B), **kwargs)
    _assert_same(ref, got)


def test_geometry_is_the_dataclass_the_solver_reads(part: PartGeometry) -> None:
    g = contact_geometry(np.zeros((1, 3)), part.vertices, np.array([[[2.0, 0.0], [-2.0, 0.0]]]), RADIUS)
    assert isinstance(g, ContactGeometry)
    assert g.edge.dtype == np.int64
    assert g.centre_inside.dtype == np.bool_


@njit(cache=False)
def _numba_cos_sin(x: F64, c: F64, s: F64) -> None:
    for i in range(x.shape[0]):
        c[i] = math.cos(x[i])
        s[i] = math.sin(x[i])


def test_numba_cos_and_sin_are_numpys() -> None:
    # The kernels compute cos θ and sin θ themselves where the reference calls np.cos/np.sin (`rot2`): on a
    # platform where numpy used SIMD routines of its own this would fail, and the kernels would need them
    # passed in (as compiled_solver does for its constant grids).
    rng = np.random.default_rng(11)
    x = np.concatenate(
        (rng.uniform(-4.0, 4.0, 500_000), rng.uniform(-1e4, 1e4, 100_000), [0.0, -0.0, np.pi, -np.pi, 1e-300])
    )
    c, s = np.empty_like(x), np.empty_like(x)
    _numba_cos_sin(x, c, s)
    _same_bits(c, np.cos(x), "cos")
    _same_bits(s, np.sin(x), "sin")


def test_polygons_that_do_not_broadcast_are_refused(part: PartGeometry) -> None:
    verts = np.stack([part.vertices] * 2)
    with pytest.raises(ValueError, match="broadcast"):
        contact_geometry(np.zeros((3, 3)), verts, np.zeros((3, 2, 2)), RADIUS)
    with pytest.raises(ValueError, match="broadcast"):
        contact_geometry_reference(np.zeros((3, 3)), verts, np.zeros((3, 2, 2)), RADIUS)
