"""Polygon and disk geometry: mass properties, validity, closest points, disk casting.

Polygons are `(n, 2)` arrays of vertices, clockwise as everywhere in Tandem (see `messages.scenario`), but
the functions that do not depend on orientation say so. Batched functions take `(..., n, 2)` vertex stacks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64, cross2

B8 = NDArray[np.bool_]
I64 = NDArray[np.int64]


def signed_area(vertices: F64) -> float:
    """Signed area [m²]: positive for counter-clockwise, negative for clockwise vertex order."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def centroid(vertices: F64) -> F64:
    """Area centroid of a simple polygon (either orientation) [m]."""
    x, y = vertices[:, 0], vertices[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    w = x * yn - xn * y
    a = 0.5 * np.sum(w)
    return np.array([np.sum((x + xn) * w), np.sum((y + yn) * w)]) / (6.0 * a)


def polar_moment_about(vertices: F64, point: F64) -> float:
    """Area polar second moment ∫(|p − point|²) dA of a simple polygon (either orientation) [m⁴]."""
    v = vertices - point
    x, y = v[:, 0], v[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    w = x * yn - xn * y
    ixx = np.sum(w * (y * y + y * yn + yn * yn)) / 12.0
    iyy = np.sum(w * (x * x + x * xn + xn * xn)) / 12.0
    return abs(float(ixx + iyy))


def radius_of_gyration(vertices: F64, com: F64) -> float:
    """Radius of gyration about `com` of a uniform lamina [m] (ρ_g in docs/physics.md §1.2)."""
    return float(np.sqrt(polar_moment_about(vertices, com) / abs(signed_area(vertices))))


def _segments_intersect(p1: F64, p2: F64, q1: F64, q2: F64) -> bool:
    d1 = cross2(q2 - q1, p1 - q1)
    d2 = cross2(q2 - q1, p2 - q1)
    d3 = cross2(p2 - p1, q1 - p1)
    d4 = cross2(p2 - p1, q2 - p1)
    return bool((d1 * d2 < 0.0) and (d3 * d4 < 0.0))


def self_intersection(vertices: F64) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges that cross, or None when the polygon is simple.

    Repeated vertices and zero-length edges also count as non-simple (reported as an edge with itself).
    """
    n = len(vertices)
    for k in range(n):
        if np.allclose(vertices[k], vertices[(k + 1) % n]):
            return (k, k)
    import shapely  # its sweep answers "simple?" in O(n log n); the pair loop below only runs for a crossing

    if n >= 3 and shapely.LinearRing(vertices).is_simple:
        return None
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if _segments_intersect(vertices[i], vertices[(i + 1) % n], vertices[j], vertices[(j + 1) % n]):
                return (i, j)
    return None


def contains_point(vertices: F64, point: F64) -> bool:
    """Whether `point` lies strictly inside the polygon (even-odd rule; either orientation)."""
    x, y = float(point[0]), float(point[1])
    inside = False
    n = len(vertices)
    for k in range(n):
        x1, y1 = vertices[k]
        x2, y2 = vertices[(k + 1) % n]
        if (y1 > y) != (y2 > y):
            x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x_cross > x:
                inside = not inside
    return inside


@dataclass(frozen=True)
class EdgeFrames:
    """Per-edge geometry of a clockwise polygon.

    Attributes:
        start: edge start vertices v_k, `(n, 2)`.
        direction: unit edge directions e_k, `(n, 2)`.
        length: edge lengths, `(n,)`.
        inward_normal: unit inward normals n_in = (e_y, −e_x), `(n, 2)`.
    """

    start: F64
    direction: F64
    length: F64
    inward_normal: F64


def edge_frames(vertices: F64) -> EdgeFrames:
    """Edge frames of a clockwise polygon (docs/physics.md §1.2)."""
    d = np.roll(vertices, -1, axis=0) - vertices
    length = np.hypot(d[:, 0], d[:, 1])
    e = d / length[:, None]
    n_in = np.stack((e[:, 1], -e[:, 0]), axis=-1)
    return EdgeFrames(start=vertices.copy(), direction=e, length=length, inward_normal=n_in)


@dataclass(frozen=True)
class ClosestPoints:
    """Closest boundary points of polygons to query points (batched).

    Attributes:
        distance: distance from query point to the boundary [m], `(...)`.
        point: closest boundary point [m], `(..., 2)`.
        edge: index of the edge holding the closest point, `(...)`.
        arc: arc length of the closest point from that edge's start vertex [m], `(...)`.
        inside: whether the query point is inside the polygon, `(...)`.
    """

    distance: F64
    point: F64
    edge: I64
    arc: F64
    inside: B8


def closest_boundary_points(vertices: F64, query: F64) -> ClosestPoints:
    """Closest point on each polygon's boundary to each query point.

    Args:
        vertices: `(B, n, 2)` world-frame polygons (either orientation).
        query: `(B, m, 2)` query points.

    Returns:
        `ClosestPoints` with leading shape `(B, m)`. Ties between edges (a vertex shared by two edges) go to the
        lower edge index, so the result is deterministic.
    """
    a = vertices[:, None, :, :]  # (B,1,n,2)
    # Index arrays instead of np.roll and np.take_along_axis: the same values, a fraction of the per-call cost
    # on the tiny arrays of one simulated world (this function runs once per physics step).
    nxt = vertices[:, _next_index(vertices.shape[1]), :]
    d = nxt[:, None, :, :] - a
    length2 = np.einsum("...i,...i->...", d, d)
    rel = query[:, :, None, :] - a  # (B,m,n,2)
    t = np.clip(np.einsum("...i,...i->...", rel, d) / length2, 0.0, 1.0)
    foot = a + t[..., None] * d
    diff = query[:, :, None, :] - foot
    dist2 = np.einsum("...i,...i->...", diff, diff)
    k = np.argmin(dist2, axis=-1)  # first minimum: lower edge index wins ties
    b_idx, m_idx = np.indices(k.shape, sparse=True)
    dist = np.sqrt(dist2[b_idx, m_idx, k])
    point = foot[b_idx, m_idx, k]
    arc = t[b_idx, m_idx, k] * np.sqrt(length2[b_idx, 0, k])
    inside = _inside_batched(vertices, query, nxt)
    return ClosestPoints(distance=dist, point=point, edge=k.astype(np.int64), arc=arc, inside=inside)


def _next_index(n: int) -> I64:
    """Index of each vertex's successor around a polygon of `n` vertices (what np.roll(…, -1) gives)."""
    return (np.arange(n) + 1) % n


def _inside_batched(vertices: F64, query: F64, nxt: F64 | None = None) -> B8:
    """Even-odd point-in-polygon for `(B, n, 2)` polygons and `(B, m, 2)` points (`nxt`: successor vertices)."""
    if nxt is None:
        nxt = vertices[:, _next_index(vertices.shape[1]), :]
    x1 = vertices[:, None, :, 0]
    y1 = vertices[:, None, :, 1]
    x2 = nxt[:, None, :, 0]
    y2 = nxt[:, None, :, 1]
    qx = query[..., 0:1]
    qy = query[..., 1:2]
    straddle = (y1 > qy) != (y2 > qy)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x1 + (qy - y1) * (x2 - x1) / np.where(y2 != y1, y2 - y1, 1.0)
    crossings = np.sum(straddle & (x_cross > qx), axis=-1)
    return np.asarray(crossings % 2 == 1)


def cast_disk(vertices: F64, start: F64, direction: F64, radius: float) -> F64:
    """Distance a disk travels from `start` along unit `direction` before it touches a polygon.

    Args:
        vertices: `(B, n, 2)` polygons.
        start: `(B, 2)` disk centres; the disk must not overlap the polygon there.
        direction: `(B, 2)` unit directions.
        radius: disk radius [m].

    Returns:
        `(B,)` travel distances [m]; +inf where the disk never touches the polygon.
    """
    a = vertices
    b = np.roll(vertices, -1, axis=1)
    d = b - a
    length = np.hypot(d[..., 0], d[..., 1])
    e = d / length[..., None]
    normal = np.stack((-e[..., 1], e[..., 0]), axis=-1)
    c0 = start[:, None, :]
    u = direction[:, None, :]
    best = np.full(start.shape[0], np.inf)
    # Offset edge lines at ±radius: the disk touches the edge's interior there.
    un = np.einsum("...i,...i->...", u, normal)
    rel = c0 - a
    sd0 = np.einsum("...i,...i->...", rel, normal)
    for side in (1.0, -1.0):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (side * radius - sd0) / un
            along = np.einsum("...i,...i->...", rel + t[..., None] * u, e)
        ok = (np.abs(un) > 1e-15) & (t >= -1e-12) & (along >= 0.0) & (along <= length)
        best = np.minimum(best, np.min(np.where(ok, t, np.inf), axis=-1))
    # Vertex circles: the disk touches a corner.
    bq = np.einsum("...i,...i->...", rel, u)
    cq = np.einsum("...i,...i->...", rel, rel) - radius * radius
    disc = bq * bq - cq
    with np.errstate(invalid="ignore"):
        t = -bq - np.sqrt(disc)
    ok = (disc >= 0.0) & (t >= -1e-12)
    best = np.minimum(best, np.min(np.where(ok, t, np.inf), axis=-1))
    return cast(F64, np.maximum(best, 0.0))


def points_inside(vertices: F64, points: F64) -> B8:
    """Which of `points` `(m, 2)` lie strictly inside the polygon `vertices` `(n, 2)` (even-odd rule)."""
    return cast(B8, _inside_batched(vertices[None], points[None])[0])
