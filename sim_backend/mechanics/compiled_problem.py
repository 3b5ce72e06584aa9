"""`contact_problem.contact_geometry` and `build_problem`, compiled with numba, one sample after another.

The numpy versions (kept as `contact_problem.contact_geometry_reference` / `build_problem_reference`) cost
numpy's per-call overhead on a single world's tiny arrays: ~40 small array operations per step. These kernels
compute the same values on float64 scalars, with the arithmetic in numpy's order so that every field agrees to
the last bit (tests/unit/test_compiled_problem.py compares bytes):

- `np.einsum` over a 2-axis and `np.sum` over 2 elements start from +0.0 and add left to right:
  (0.0 + a0 b0) + a1 b1. The leading +0.0 only matters for the sign of a zero (−0.0 + −0.0 gives +0.0 there).
- `np.clip` keeps NaN and −0.0; `np.maximum` propagates NaN; `np.argmin` takes the first NaN, else the first
  minimum (the lower edge index wins ties).
- cos and sin of the part angle: numpy's float64 cos/sin (`rot2`) and numba's `math.cos`/`math.sin` both
  call the C library here, bit for bit (tests/unit/test_compiled_problem.py checks millions of angles, so a
  platform where numpy uses SIMD routines of its own would fail there). Computing them in the kernel saves
  two numpy calls per step; `compiled_solver` passes in the values of its constant grids instead.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from geometry.linalg import F64
from sim_backend.mechanics.compiled_kernel import kernel


@kernel
def _dot2(a0: float, a1: float, b0: float, b1: float) -> float:
    # einsum's accumulator starts at +0.0: the sum of two −0.0 products is +0.0 there, as here.
    return (0.0 + a0 * b0) + a1 * b1


@kernel
def _clip01(x: float) -> float:
    # np.clip: NaN and −0.0 pass through unchanged.
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@kernel
def geometry_batch(
    vertices_body: F64,
    pose: F64,
    centres: F64,
    radius: float,
    gap: F64,
    point: F64,
    normal: F64,
    edge: Any,
    arc: F64,
    inside: Any,
) -> None:
    """Closest-point geometry of `centres` `(B, m, 2)` against the posed polygons, into the output arrays.

    `vertices_body` is `(1, n, 2)` (one polygon for every sample) or `(B, n, 2)`.
    """
    B = pose.shape[0]
    m = centres.shape[1]
    n = vertices_body.shape[1]
    wx = np.empty(n)
    wy = np.empty(n)
    # Per edge, as closest_boundary_points: d = next − start, |d|², and per query the clipped foot parameter.
    dx = np.empty(n)
    dy = np.empty(n)
    len2 = np.empty(n)
    for b in range(B):
        vb = vertices_body[0] if vertices_body.shape[0] == 1 else vertices_body[b]
        c, s = math.cos(pose[b, 2]), math.sin(pose[b, 2])
        px, py = pose[b, 0], pose[b, 1]
        for k in range(n):
            # transform_points: einsum("...ij,...nj->...ni", R, p) + pose[:2], R = [[c, −s], [s, c]].
            wx[k] = _dot2(c, -s, vb[k, 0], vb[k, 1]) + px
            wy[k] = _dot2(s, c, vb[k, 0], vb[k, 1]) + py
        for k in range(n):
            k1 = k + 1 if k + 1 < n else 0
            dx[k] = wx[k1] - wx[k]
            dy[k] = wy[k1] - wy[k]
            len2[k] = _dot2(dx[k], dy[k], dx[k], dy[k])
        for j in range(m):
            qx, qy = centres[b, j, 0], centres[b, j, 1]
            best = 0
            best_d2 = np.nan
            best_t = 0.0
            best_fx = 0.0
            best_fy = 0.0
            crossings = 0
            for k in range(n):
                rx = qx - wx[k]
                ry = qy - wy[k]
                t = _clip01(_dot2(rx, ry, dx[k], dy[k]) / len2[k])
                fx = wx[k] + t * dx[k]
                fy = wy[k] + t * dy[k]
                ex = qx - fx
                ey = qy - fy
                d2 = _dot2(ex, ey, ex, ey)
                # np.argmin: the first NaN if any, else the first minimum.
                if k == 0 or (not math.isnan(best_d2) and (math.isnan(d2) or d2 < best_d2)):
                    best, best_d2, best_t, best_fx, best_fy = k, d2, t, fx, fy
                # _inside_batched: even-odd crossings of the ray to +x.
                k1 = k + 1 if k + 1 < n else 0
                y1, y2 = wy[k], wy[k1]
                if (y1 > qy) != (y2 > qy):
                    den = y2 - y1 if y2 != y1 else 1.0
                    x_cross = wx[k] + (qy - y1) * (wx[k1] - wx[k]) / den
                    if x_cross > qx:
                        crossings += 1
            dist = math.sqrt(best_d2)
            inn = crossings % 2 == 1
            point[b, j, 0] = best_fx
            point[b, j, 1] = best_fy
            edge[b, j] = best
            arc[b, j] = best_t * math.sqrt(len2[best])
            inside[b, j] = inn
            # contact_geometry: n = (P − C) / max(dist, 1e-15), reversed for a centre inside the part.
            dd = dist if (math.isnan(dist) or dist >= 1e-15) else 1e-15
            nx = (best_fx - qx) / dd
            ny = (best_fy - qy) / dd
            if inn:
                normal[b, j, 0] = -nx
                normal[b, j, 1] = -ny
                gap[b, j] = -dist - radius
            else:
                normal[b, j, 0] = nx
                normal[b, j, 1] = ny
                gap[b, j] = dist - radius


@kernel
def problem_batch(
    pose: F64,
    point: F64,
    normal: F64,
    gap: F64,
    velocities: F64,
    supports_body: F64,
    spins: F64,
    has_spins: bool,
    spin_radius: float,
    dt_s: float,
    has_dt: bool,
    contact_gap_m: float,
    length_scale_m: float,
    N: F64,
    T: F64,
    bn: F64,
    bt: F64,
    active: Any,
    offsets: F64,
    length: F64,
) -> None:
    """The rows, right-hand sides, activity, support offsets and length scales of `build_problem`."""
    B = pose.shape[0]
    m = normal.shape[1]
    for b in range(B):
        x0, y0 = pose[b, 0], pose[b, 1]
        for j in range(m):
            n0, n1 = normal[b, j, 0], normal[b, j, 1]
            t0, t1 = -n1, n0  # t = J n
            l0 = point[b, j, 0] - x0
            l1 = point[b, j, 1] - y0
            N[b, j, 0] = n0
            N[b, j, 1] = n1
            N[b, j, 2] = l0 * n1 - l1 * n0
            T[b, j, 0] = t0
            T[b, j, 1] = t1
            T[b, j, 2] = l0 * t1 - l1 * t0
            v0, v1 = velocities[b, j, 0], velocities[b, j, 1]
            rn = _dot2(n0, n1, v0, v1)
            if has_dt:
                rn = rn - gap[b, j] / dt_s
            bn[b, j] = rn
            rt = _dot2(t0, t1, v0, v1)
            if has_spins:
                rt = rt + spins[b, j] * spin_radius
            bt[b, j] = rt
            active[b, j] = gap[b, j] < contact_gap_m
        length[b] = length_scale_m
        c, s = math.cos(pose[b, 2]), math.sin(pose[b, 2])
        for k in range(supports_body.shape[1]):
            # einsum("bij,bkj->bki", R, supports), R = [[c, −s], [s, c]].
            sx, sy = supports_body[b, k, 0], supports_body[b, k, 1]
            offsets[b, k, 0] = _dot2(c, -s, sx, sy)
            offsets[b, k, 1] = _dot2(s, c, sx, sy)
