"""The product's contact solver: the contact-mode enumeration, compiled with numba for one problem at a time.

`solve_contacts` returns the same `ContactSolutions` as `contact_solver_reference.solve_contacts_reference` (all 16 mode
pairs, merged by twist, with the same `truncated` flag and plane minimisers), but each problem is solved by
scalar code compiled once (nopython, `cache=True`) instead of by numpy on batch arrays, so a single problem
costs microseconds rather than numpy's per-call overhead. It is the product's solver (`stepper.PRODUCTION_SOLVER`);
the numpy one is the reference the tests compare it with.

Translation. Every kernel is the numpy code of `contact_solver_reference` / `support_friction` / `geometry.linalg`
rewritten path by path on plain float64 scalars, with the arithmetic in the same order so that the results
agree to the last bit where numpy's own order is known:

- `np.sum` over 3 elements adds left to right, ((a0 + a1) + a2).
- `np.einsum("...i,...i->...")` (`dot`) over a contiguous 3-axis adds ((t0 + t2) + t1) (two SIMD lanes, then
  the lanes; 4 terms: (t0 + t2) + (t1 + t3)). `_dot3`/`_dot4` follow that. Measured the same with numpy's
  AVX-512 and AVX2 dispatch disabled (`NPY_DISABLE_CPU_FEATURES="X86_V4 X86_V3"`, numpy 2.4), so machines
  without AVX-512 get the same bits; the tests of this module pass in both settings.
- The 4-term Gram sums of k = 4 (`einsum("bki,bkj->bij")`) add left to right; the 3-operand einsum of the
  pivot test forms (c Q) u and adds over (support, component) in that order.
- Transcendental values that numpy computes with its own SIMD routines (tan of the scan grid's angles, the
  candidate directions' cos/sin) are computed by numpy once and passed in as arrays, as is the step ladder.
- `np.maximum`/`np.minimum`/`np.argmin` NaN semantics are kept where a NaN can reach them.

The compiled solver never raises on a division by zero (error_model="numpy"), like the numpy code under
`np.errstate`.
"""

from __future__ import annotations

import math
import os
import threading
from typing import Any, NamedTuple

import numba
import numpy as np

from geometry.linalg import F64
from sim_backend.mechanics.compiled_kernel import kernel, parallel_kernel
from sim_backend.mechanics.contact_types import (
    ALL_GROUPS,
    DEFAULT_SETTINGS,
    K1_PAIRS,
    K2_PAIRS,
    K2_START,
    K3_START,
    PLANE_STEP_LADDER,
    ROOT_SLACK,
    ContactProblem,
    ContactSolutions,
    ModeGroup,
    SolverSettings,
    scan_tangents,
    slot_modes,
)
from sim_backend.mechanics.support_friction import REST_SPEED_M_S

_REST2 = REST_SPEED_M_S**2
# Every call allocates its outputs afresh (megabytes for a large batch): the shell keeps glibc from handing them
# back to the kernel between calls (tandem.compute.allocator), a process-wide setting this module never makes.
# Mode groups as bits, in slot order (contact_types.ModeGroup).
G_K4, G_K3, G_K2, G_K1, G_K0 = 1, 2, 4, 8, 16
_GROUP_BITS = {
    ModeGroup.STICK_STICK: G_K4,
    ModeGroup.STICK_SLIDE: G_K3,
    ModeGroup.TWO_ROWS: G_K2,
    ModeGroup.ONE_SLIDE: G_K1,
    ModeGroup.FREE: G_K0,
}


def group_bits(groups: frozenset[ModeGroup]) -> int:
    """The bit mask of `groups`."""
    return sum(_GROUP_BITS[g] for g in groups)


_INV_PHI = 0.5 * (np.sqrt(5.0) - 1.0)
_ANG = np.arange(8) * (np.pi / 4.0)
_DIRS = np.ascontiguousarray(np.stack((np.cos(_ANG), np.sin(_ANG)), axis=-1))
_LADDER_ARR = np.ascontiguousarray(PLANE_STEP_LADDER, dtype=np.float64)
DIRS, LADDER = _DIRS, _LADDER_ARR
"""The solver's constant grids (search directions, the plane minimisation's step ladder), for `compiled_step`."""
PLANE_SLOTS = len(K1_PAIRS)
"""Plane minimisers per problem (one per single-slide mode)."""
_K2_PAIRS = len(K2_PAIRS)  # the slot layout's (contact_types.slot_layout), as compile-time constants
ALL_BITS = group_bits(ALL_GROUPS)
"""The bit mask of every mode group (the full enumeration)."""


# ---------------------------------------------------------------------------------------------------------
# Scalar building blocks (geometry.linalg, support_friction).


@kernel
def _dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    return (a0 * b0 + a2 * b2) + a1 * b1


@kernel
def _dotv(a: F64, b: F64) -> float:
    return float((a[0] * b[0] + a[2] * b[2]) + a[1] * b[1])


@kernel
def _normv(a: F64) -> float:
    return math.sqrt(_dotv(a, a))


@kernel
def _cross(a: F64, b: F64, out: F64) -> None:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@kernel
def _nmax(a: float, b: float) -> float:
    """np.maximum: NaN propagates."""
    if math.isnan(a):
        return a
    if math.isnan(b):
        return b
    return a if a >= b else b


@kernel
def _nmin(a: float, b: float) -> float:
    if math.isnan(a):
        return a
    if math.isnan(b):
        return b
    return a if a <= b else b


@kernel
def _solve3_rows(r0: F64, r1: F64, r2: F64, rhs: F64, x: F64) -> float:
    # Cofactors as scalars (`_cross` of the rows), not arrays: this runs several times per problem.
    c00, c01, c02 = r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2], r1[0] * r2[1] - r1[1] * r2[0]
    c10, c11, c12 = r2[1] * r0[2] - r2[2] * r0[1], r2[2] * r0[0] - r2[0] * r0[2], r2[0] * r0[1] - r2[1] * r0[0]
    c20, c21, c22 = r0[1] * r1[2] - r0[2] * r1[1], r0[2] * r1[0] - r0[0] * r1[2], r0[0] * r1[1] - r0[1] * r1[0]
    det = _dot3(r0[0], r0[1], r0[2], c00, c01, c02)
    inv = 1.0 / det if det != 0.0 else np.nan
    x[0] = ((c00 * rhs[0] + c10 * rhs[1]) + c20 * rhs[2]) * inv
    x[1] = ((c01 * rhs[0] + c11 * rhs[1]) + c21 * rhs[2]) * inv
    x[2] = ((c02 * rhs[0] + c12 * rhs[1]) + c22 * rhs[2]) * inv
    return float(det)


@kernel
def _solve3_cols(g0: F64, g1: F64, g2: F64, rhs: F64, x: F64) -> float:
    cx, cy, cz = g1[1] * g2[2] - g1[2] * g2[1], g1[2] * g2[0] - g1[0] * g2[2], g1[0] * g2[1] - g1[1] * g2[0]
    det = _dot3(g0[0], g0[1], g0[2], cx, cy, cz)
    inv = 1.0 / det if det != 0.0 else np.nan
    x0 = _dot3(rhs[0], rhs[1], rhs[2], cx, cy, cz) * inv
    cx, cy, cz = rhs[1] * g2[2] - rhs[2] * g2[1], rhs[2] * g2[0] - rhs[0] * g2[2], rhs[0] * g2[1] - rhs[1] * g2[0]
    x1 = _dot3(g0[0], g0[1], g0[2], cx, cy, cz) * inv
    cx, cy, cz = g1[1] * rhs[2] - g1[2] * rhs[1], g1[2] * rhs[0] - g1[0] * rhs[2], g1[0] * rhs[1] - g1[1] * rhs[0]
    x[0], x[1] = x0, x1
    x[2] = _dot3(g0[0], g0[1], g0[2], cx, cy, cz) * inv
    return float(det)


@kernel
def _friction_wrench(xi: F64, a: F64, fw: F64, eps: float, length: float, out: F64) -> None:
    vx, vy, om = xi[0], xi[1], xi[2]
    ss = (vx * vx + vy * vy) + (length * om) * (length * om)
    reg2 = eps * eps * ss + _REST2
    fx = fy = mom = ws = 0.0
    for i in range(3):
        ux = vx - om * a[i, 1]
        uy = vy + om * a[i, 0]
        s = math.sqrt((ux * ux + uy * uy) + reg2)
        w = fw[i] / s
        fxi = -w * ux
        fyi = -w * uy
        mi = a[i, 0] * fyi - a[i, 1] * fxi
        if i == 0:
            fx, fy, mom, ws = fxi, fyi, mi, w
        else:
            fx += fxi
            fy += fyi
            mom += mi
            ws += w
    reg = -eps * eps * ws
    out[0] = fx + reg * vx
    out[1] = fy + reg * vy
    out[2] = mom + reg * (length * length) * om


# ---------------------------------------------------------------------------------------------------------
# k = 3.


@kernel
def _solve_k3(
    N: F64,
    T: F64,
    bn: F64,
    bt: F64,
    active: Any,
    a: F64,
    fw: F64,
    mu: float,
    length: float,
    eps: float,
    tf: float,
    tv: float,
    valid: Any,
    twist: F64,
    lam_n: F64,
    lam_t: F64,
    base: int,
    ws: F64,
) -> None:
    o = 0  # scratch views into `ws`: one allocation per batch, not per problem
    rhs = ws[o : o + 3]
    o += 3
    xi = ws[o : o + 3]
    o += 3
    wf = ws[o : o + 3]
    o += 3
    gk = ws[o : o + 3]
    o += 3
    lam = ws[o : o + 3]
    o += 3
    for c in range(4):
        j = 0 if c < 2 else 1
        k = 1 - j
        sign = -1.0 if c % 2 == 0 else 1.0
        Nj, Tj, Nk, Tk = N[j], T[j], N[k], T[k]
        rhs[0], rhs[1], rhs[2] = bn[j], bt[j], bn[k]
        det = _solve3_rows(Nj, Tj, Nk, rhs, xi)
        ok = abs(det) > 1e-12 * _normv(Nj) * _normv(Tj) * _normv(Nk)
        if not ok:
            xi[:] = 0.0
        _friction_wrench(xi, a, fw, eps, length, wf)
        sm = sign * mu
        for i in range(3):
            gk[i] = Nk[i] + sm * Tk[i]
            wf[i] = -wf[i]
        detg = _solve3_cols(Nj, Tj, gk, wf, lam)
        ok = ok and abs(detg) > 1e-12 * _normv(Nj) * _normv(Tj) * _normv(gk)
        if not ok:
            lam[:] = 0.0
        ln_j, lt_j, ln_k = lam[0], lam[1], lam[2]
        lt_k = sm * ln_k
        vt_k = _dotv(Tk, xi) - bt[k]
        ok = ok and (ln_j >= -tf) and (abs(lt_j) <= mu * ln_j + tf)
        ok = ok and (ln_k >= -tf) and (-sign * vt_k >= -tv)
        ok = ok and active[j] and active[k]
        s = base + c
        valid[s] = ok
        twist[s] = xi
        lam_n[s, j], lam_n[s, k] = ln_j, ln_k
        lam_t[s, j], lam_t[s, k] = lt_j, lt_k


# ---------------------------------------------------------------------------------------------------------
# k = 2: the line h(α) (a `_Line` as a (5, 3) array: e, f, q0, q1, q2).


@kernel
def _h(alpha: float, ln: F64) -> float:
    h = 0.0
    for i in range(3):
        s2 = math.sqrt((ln[4, i] * alpha + 2.0 * ln[3, i]) * alpha + ln[2, i])
        h += (ln[1, i] * alpha + ln[0, i]) / s2
    return h


@kernel
def _h_dh(alpha: float, ln: F64) -> tuple[float, float]:
    h = 0.0
    dh = 0.0
    for i in range(3):
        f = ln[1, i]
        num = ln[0, i] + f * alpha
        slope = ln[3, i] + ln[4, i] * alpha
        s2 = ln[2, i] + alpha * (ln[3, i] + slope)
        inv_s = 1.0 / math.sqrt(s2)
        h += num * inv_s
        dh += (f - num * slope / s2) * inv_s
    return h, dh


@kernel
def _h_grid(grid: F64, ln: F64, out: F64) -> None:
    """`_h` at every grid point, with the line's coefficients held in registers (the scan's hot loop)."""
    e0, e1, e2 = ln[0, 0], ln[0, 1], ln[0, 2]
    f0, f1, f2 = ln[1, 0], ln[1, 1], ln[1, 2]
    a0, a1, a2 = ln[2, 0], ln[2, 1], ln[2, 2]
    b0, b1, b2 = 2.0 * ln[3, 0], 2.0 * ln[3, 1], 2.0 * ln[3, 2]
    c0, c1, c2 = ln[4, 0], ln[4, 1], ln[4, 2]
    for m in range(grid.shape[0]):
        x = grid[m]
        h = 0.0 + (f0 * x + e0) / math.sqrt((c0 * x + b0) * x + a0)
        h += (f1 * x + e1) / math.sqrt((c1 * x + b1) * x + a1)
        h += (f2 * x + e2) / math.sqrt((c2 * x + b2) * x + a2)
        out[m] = h


@kernel
def _merge3(runs: F64, P: int, out: F64) -> None:
    """Merge three sorted runs of length P (no NaN) into `out`, ascending."""
    i0, i1, i2 = 0, P, 2 * P
    for m in range(3 * P):
        best = -1
        v = 0.0
        if i0 < P:
            best, v = 0, runs[i0]
        if i1 < 2 * P and (best < 0 or runs[i1] < v):
            best, v = 1, runs[i1]
        if i2 < 3 * P and (best < 0 or runs[i2] < v):
            best, v = 2, runs[i2]
        out[m] = v
        if best == 0:
            i0 += 1
        elif best == 1:
            i1 += 1
        else:
            i2 += 1


@kernel
def _golden(lo: float, hi: float, sgn: float, ln: F64) -> float:
    inv_phi = _INV_PHI
    c = hi - inv_phi * (hi - lo)
    d = lo + inv_phi * (hi - lo)
    fc = sgn * _h(c, ln)
    fd = sgn * _h(d, ln)
    for _ in range(30):
        if fc < fd:
            hi = d
            c_new = hi - inv_phi * (hi - lo)
            d_new = c
            fx = sgn * _h(c_new, ln)
            fd = fc
            fc = fx
        else:
            lo = c
            c_new = d
            d_new = lo + inv_phi * (hi - lo)
            fx = sgn * _h(d_new, ln)
            fc = fd
            fd = fx
        c, d = c_new, d_new
    return 0.5 * (lo + hi)


@kernel
def _refine(lo: float, hi: float, hlo: float, ln: F64) -> float:
    for _ in range(6):
        mid = 0.5 * (lo + hi)
        hm = _h(mid, ln)
        if np.signbit(hm) == np.signbit(hlo):
            lo = mid
            hlo = hm
        else:
            hi = mid
    x = 0.5 * (lo + hi)
    best = x
    best_h = np.inf
    for _ in range(8):
        hx, dhx = _h_dh(x, ln)
        if abs(hx) < best_h:
            best = x
            best_h = abs(hx)
        if np.signbit(hx) == np.signbit(hlo):
            lo = x
            hlo = hx
        else:
            hi = x
        step = x - hx / dhx
        nxt = step if np.isfinite(step) and step >= lo and step <= hi else 0.5 * (lo + hi)
        if nxt == x:
            # A fixed point: every later iteration would evaluate the same x, keep `best` and the bracket, and
            # step to x again, so stopping here returns what the remaining iterations would.
            break
        x = nxt
    return best


@kernel
def _solve_k2(
    N: F64,
    T: F64,
    bn: F64,
    bt: F64,
    active: Any,
    a: F64,
    fw: F64,
    mu: float,
    length: float,
    eps: float,
    tan_beta: F64,
    max_roots: int,
    tf: float,
    tv: float,
    rtol: float,
    valid: Any,
    twist: F64,
    lam_n: F64,
    lam_t: F64,
    base: int,
    ws: F64,
) -> bool:
    R = max_roots + 2
    P = tan_beta.shape[0]
    G = 3 * P
    truncated = False
    o = 0  # scratch views into `ws`: one allocation per batch, not per problem
    R0 = ws[o : o + 3]
    o += 3
    R1 = ws[o : o + 3]
    o += 3
    G0 = ws[o : o + 3]
    o += 3
    G1 = ws[o : o + 3]
    o += 3
    z = ws[o : o + 3]
    o += 3
    y = ws[o : o + 3]
    o += 3
    xi_p = ws[o : o + 3]
    o += 3
    xi = ws[o : o + 3]
    o += 3
    wf = ws[o : o + 3]
    o += 3
    cr = ws[o : o + 3]
    o += 3
    ln = ws[o : o + 5 * 3].reshape((5, 3))
    o += 5 * 3
    grid = ws[o : o + G]
    o += G
    runs = ws[o : o + G]
    o += G
    hg = ws[o : o + G]
    o += G
    lo_s = ws[o : o + R]
    o += R
    hi_s = ws[o : o + R]
    o += R
    hlo_s = ws[o : o + R]
    o += R
    slot = ws[o : o + R]
    slot[:] = 0.0
    o += R
    e2 = eps * eps
    fsum = (fw[0] + fw[1]) + fw[2]
    for mi in range(6):
        slide = mi < 4
        if slide:
            s0 = -1.0 if mi < 2 else 1.0
            s1 = -1.0 if mi % 2 == 0 else 1.0
            b0, b1 = bn[0], bn[1]
            for i in range(3):
                R0[i] = N[0, i]
                R1[i] = N[1, i]
                G0[i] = N[0, i] + (s0 * mu) * T[0, i]
                G1[i] = N[1, i] + (s1 * mu) * T[1, i]
            j = 0
        else:
            s0 = s1 = 0.0
            j = 0 if mi == 4 else 1
            b0, b1 = bn[j], bt[j]
            for i in range(3):
                R0[i] = N[j, i]
                R1[i] = T[j, i]
                G0[i] = N[j, i]
                G1[i] = T[j, i]
        k = 1 - j
        _cross(R0, R1, z)
        zn = _normv(z)
        ok = zn > 1e-12 * _normv(R0) * _normv(R1)
        zd = zn if ok else 1.0
        for i in range(3):
            z[i] = z[i] / zd
        g00, g01, g11 = _dotv(R0, R0), _dotv(R0, R1), _dotv(R1, R1)
        gram_det = g00 * g11 - g01 * g01 if ok else 1.0
        c0 = (g11 * b0 - g01 * b1) / gram_det
        c1 = (g00 * b1 - g01 * b0) / gram_det
        for i in range(3):
            xi_p[i] = c0 * R0[i] + c1 * R1[i]
        _cross(G0, G1, y)
        yy = _dotv(y, y)
        ok = ok and math.sqrt(yy) > 1e-12 * _normv(G0) * _normv(G1)
        if not ok:
            yy = 1.0
        # _line
        L2 = length * length
        d_yx = _dot3(y[0], y[1], y[2], xi_p[0], xi_p[1], L2 * xi_p[2])
        d_yz = _dot3(y[0], y[1], y[2], z[0], z[1], L2 * z[2])
        d_xx = _dot3(xi_p[0], xi_p[1], xi_p[2], xi_p[0], xi_p[1], L2 * xi_p[2])
        d_xz = _dot3(xi_p[0], xi_p[1], xi_p[2], z[0], z[1], L2 * z[2])
        d_zz = _dot3(z[0], z[1], z[2], z[0], z[1], L2 * z[2])
        for i in range(3):
            px, py = xi_p[0] - xi_p[2] * a[i, 1], xi_p[1] + xi_p[2] * a[i, 0]
            qx, qy = z[0] - z[2] * a[i, 1], z[1] + z[2] * a[i, 0]
            cx, cy = fw[i] * (y[0] - y[2] * a[i, 1]), fw[i] * (y[1] + y[2] * a[i, 0])
            ln[0, i] = (cx * px + cy * py) + e2 * fw[i] * d_yx
            ln[1, i] = (cx * qx + cy * qy) + e2 * fw[i] * d_yz
            ln[2, i] = (px * px + py * py) + e2 * d_xx
            ln[3, i] = (px * qx + py * qy) + e2 * d_xz
            ln[4, i] = (qx * qx + qy * qy) + e2 * d_zz
        if not ok:
            # numpy's solver masks this mode's brackets: no slot, no truncation, whatever its grid holds.
            for r in range(R):
                valid[base + mi * R + r] = False
            continue
        # _scan_grid: each support's points are sorted already (width > 0, tan β increasing), so merging the
        # three runs gives np.sort's array without a sort (a NaN run falls back to the sort).
        finite = True
        for i in range(3):
            q0, q1, q2 = ln[2, i], ln[3, i], ln[4, i]
            pos = q2 > 0.0
            q2s = q2 if pos else 1.0
            centre = -q1 / q2s if pos else 0.0
            width = math.sqrt(_nmax(q0 * q2s - q1 * q1, 0.0)) / q2s if pos else 1.0
            width = _nmax(width, 1e-15 * (1.0 + abs(centre)))
            for m in range(P):
                v = centre + width * tan_beta[m]
                runs[i * P + m] = v
                finite = finite and not math.isnan(v)
        if finite:
            _merge3(runs, P, grid)
        else:
            grid[:] = runs
            grid.sort()
        # _root_brackets
        _h_grid(grid, ln, hg)
        n_change = 0
        for m in range(G - 1):
            if ok and np.signbit(hg[m]) != np.signbit(hg[m + 1]):
                if n_change < max_roots:
                    lo_s[n_change] = grid[m]
                    hi_s[n_change] = grid[m + 1]
                    hlo_s[n_change] = hg[m]
                n_change += 1
        for r in range(max_roots):
            slot[r] = r < n_change
        n_dip = 0
        first = -1
        for m in range(1, G - 1):
            am = abs(hg[m])
            if (
                ok
                and am < abs(hg[m - 1])
                and am < abs(hg[m + 1])
                and np.signbit(hg[m]) == np.signbit(hg[m - 1])
                and np.signbit(hg[m]) == np.signbit(hg[m + 1])
            ):
                if first < 0:
                    first = m
                n_dip += 1
        trunc_m = n_change > max_roots
        pair = False
        if n_dip > 0:
            aa, bb, ha = grid[first - 1], grid[first + 1], hg[first - 1]
            sgn = -1.0 if np.signbit(ha) else 1.0
            xe = _golden(aa, bb, sgn, ln)
            he = _h(xe, ln)
            pair = np.signbit(he) != np.signbit(ha)
            trunc_m = trunc_m or (n_dip > 1 and pair)
            lo_s[max_roots], hi_s[max_roots], hlo_s[max_roots] = aa, xe, ha
            lo_s[max_roots + 1], hi_s[max_roots + 1], hlo_s[max_roots + 1] = xe, bb, he
        slot[max_roots] = pair
        slot[max_roots + 1] = pair
        truncated = truncated or trunc_m
        for r in range(R):
            s = base + mi * R + r
            if not slot[r]:
                valid[s] = False
                continue
            alpha = _refine(lo_s[r], hi_s[r], hlo_s[r], ln)
            for i in range(3):
                xi[i] = xi_p[i] + alpha * z[i]
            _friction_wrench(xi, a, fw, eps, length, wf)
            _cross(wf, G1, cr)
            lam0 = -_dotv(cr, y) / yy
            _cross(G0, wf, cr)
            lam1 = -_dotv(cr, y) / yy
            for i in range(3):
                cr[i] = (wf[i] + lam0 * G0[i]) + lam1 * G1[i]
            good = ok and _normv(cr) <= rtol * (1.0 + fsum)
            if slide:
                vt0 = _dotv(T[0], xi) - bt[0]
                vt1 = _dotv(T[1], xi) - bt[1]
                cond = (lam0 >= -tf) and (lam1 >= -tf) and (-s0 * vt0 >= -tv) and (-s1 * vt1 >= -tv)
                cond = cond and active[0] and active[1]
                lam_n[s, 0], lam_n[s, 1] = lam0, lam1
                lam_t[s, 0], lam_t[s, 1] = s0 * mu * lam0, s1 * mu * lam1
            else:
                vn_k = _dotv(N[k], xi) - bn[k]
                cond = (lam0 >= -tf) and (abs(lam1) <= mu * lam0 + tf)
                cond = cond and active[j] and ((vn_k >= -tv) or not active[k])
                lam_n[s, j], lam_n[s, k] = lam0, 0.0
                lam_t[s, j], lam_t[s, k] = lam1, 0.0
            valid[s] = good and cond
            twist[s] = xi
    return truncated


# ---------------------------------------------------------------------------------------------------------
# k = 1: the plane minimisation (p0 `(3, 2)`, Q `(3, 2, 2)`, β a 2-vector).


@kernel
def _sum_of_norms(b0: float, b1: float, p0: F64, Q: F64, fw: F64, r0: float, e2: float) -> float:
    base = r0 + e2 * (b0 * b0 + b1 * b1)
    total = 0.0
    for i in range(3):
        ux = p0[i, 0] + Q[i, 0, 0] * b0 + Q[i, 0, 1] * b1
        uy = p0[i, 1] + Q[i, 1, 0] * b0 + Q[i, 1, 1] * b1
        total += fw[i] * math.sqrt(((ux * ux) + (uy * uy)) + base)
    return total


@kernel
def _newton_pieces(b0: float, b1: float, p0: F64, Q: F64, fw: F64, r0: float, e2: float) -> tuple[float, ...]:
    f = g0 = g1 = h00 = h01 = h11 = 0.0
    for i in range(3):
        q00, q01, q10, q11 = Q[i, 0, 0], Q[i, 0, 1], Q[i, 1, 0], Q[i, 1, 1]
        ux = p0[i, 0] + q00 * b0 + q01 * b1
        uy = p0[i, 1] + q10 * b0 + q11 * b1
        s2 = ux * ux + uy * uy + r0 + e2 * (b0 * b0 + b1 * b1)
        s = math.sqrt(s2)
        w_s = fw[i] / s
        qu0 = q00 * ux + q10 * uy + e2 * b0
        qu1 = q01 * ux + q11 * uy + e2 * b1
        w_s3 = w_s / s2
        t_f = fw[i] * s
        t_g0 = w_s * qu0
        t_g1 = w_s * qu1
        t_h00 = w_s * (q00 * q00 + q10 * q10 + e2) - w_s3 * qu0 * qu0
        t_h01 = w_s * (q00 * q01 + q10 * q11) - w_s3 * qu0 * qu1
        t_h11 = w_s * (q01 * q01 + q11 * q11 + e2) - w_s3 * qu1 * qu1
        if i == 0:
            f, g0, g1, h00, h01, h11 = t_f, t_g0, t_g1, t_h00, t_h01, t_h11
        else:
            f += t_f
            g0 += t_g0
            g1 += t_g1
            h00 += t_h00
            h01 += t_h01
            h11 += t_h11
    return f, g0, g1, h00, h01, h11


@kernel
def _minimise(
    b0: float, b1: float, p0: F64, Q: F64, fw: F64, r0: float, e2: float, ladder: F64
) -> tuple[float, float, bool]:
    scale = (fw[0] + fw[1]) + fw[2]
    for _ in range(80):
        f0, g0, g1, H00, H01, H11 = _newton_pieces(b0, b1, p0, Q, fw, r0, e2)
        det = H00 * H11 - H01 * H01
        good = (det > 0.0) and (H00 > 0.0)
        if good:
            sx = -(H11 * g0 - H01 * g1) / det
            sy = -(-H01 * g0 + H00 * g1) / det
        else:
            sx = -g0 / scale
            sy = -g1 / scale
        gnorm = math.sqrt(g0 * g0 + g1 * g1)
        snorm = math.sqrt(sx * sx + sy * sy)
        bnorm = math.sqrt(b0 * b0 + b1 * b1)
        if (gnorm <= 1e-12 * scale) or (good and snorm <= 1e-13 * (1.0 + bnorm)):
            return b0, b1, True
        gstep = g0 * sx + g1 * sy
        ft = _sum_of_norms(b0 + sx, b1 + sy, p0, Q, fw, r0, e2)
        resolved = -gstep > 1e-13 * f0
        t = 1.0
        if (ft > f0 + 1e-4 * gstep) and resolved and good:
            t = 0.0
            for m in range(ladder.shape[0]):
                lm = ladder[m]
                if _sum_of_norms(b0 + lm * sx, b1 + lm * sy, p0, Q, fw, r0, e2) <= f0 + 1e-4 * lm * gstep:
                    t = lm
                    break
            if t == 0.0:
                fac = snorm / _nmax(math.sqrt(g0 * g0 + g1 * g1), 1e-300)
                sx = -g0 * fac
                sy = -g1 * fac
                for m in range(ladder.shape[0]):
                    lm = ladder[m]
                    if _sum_of_norms(b0 + lm * sx, b1 + lm * sy, p0, Q, fw, r0, e2) < f0:
                        t = lm
                        break
        b0 = b0 + t * sx
        b1 = b1 + t * sy
    return b0, b1, False


@kernel
def _solve_k1(
    N: F64,
    T: F64,
    bn: F64,
    bt: F64,
    active: Any,
    a: F64,
    fw: F64,
    mu: float,
    length: float,
    eps: float,
    dirs: F64,
    ladder: F64,
    warm: F64,
    has_warm: bool,
    tf: float,
    tv: float,
    rtol: float,
    valid: Any,
    twist: F64,
    lam_n: F64,
    lam_t: F64,
    base: int,
    plane: F64,
    ws: F64,
) -> bool:
    e2 = eps * eps
    unconverged = False
    o = 0  # scratch views into `ws`: one allocation per batch, not per problem
    us = ws[o : o + 3]
    us[0] = 1.0
    us[1] = 1.0
    us[2] = 1.0 / length
    o += 3
    g = ws[o : o + 3]
    o += 3
    gs = ws[o : o + 3]
    o += 3
    ghat = ws[o : o + 3]
    o += 3
    ref = ws[o : o + 3]
    o += 3
    e1 = ws[o : o + 3]
    o += 3
    e2v = ws[o : o + 3]
    o += 3
    x0 = ws[o : o + 3]
    o += 3
    p0 = ws[o : o + 3 * 2].reshape((3, 2))
    o += 3 * 2
    Q = ws[o : o + 3 * 2 * 2].reshape((3, 2, 2))
    o += 3 * 2 * 2
    u = ws[o : o + 3 * 2].reshape((3, 2))
    o += 3 * 2
    xi = ws[o : o + 3]
    o += 3
    wf = ws[o : o + 3]
    o += 3
    rel = ws[o : o + 3]
    o += 3
    fsum = (fw[0] + fw[1]) + fw[2]
    # The cold start's candidate twists (`_candidate_twists`), K = 36.
    cand = ws[o : o + 36 * 3].reshape((36, 3))
    o += 36 * 3
    cand[0, 0], cand[0, 1], cand[0, 2] = 0.0, -0.0, 1.0
    for i in range(3):
        cand[1 + i, 0], cand[1 + i, 1], cand[1 + i, 2] = a[i, 1], -a[i, 0], 1.0
    for r, radius in enumerate((0.5, 1.5, 4.0)):
        for m in range(8):
            cx = radius * length * dirs[m, 0]
            cy = radius * length * dirs[m, 1]
            cand[4 + 8 * r + m, 0], cand[4 + 8 * r + m, 1], cand[4 + 8 * r + m, 2] = cy, -cx, 1.0
    for m in range(8):
        cand[28 + m, 0], cand[28 + m, 1], cand[28 + m, 2] = dirs[m, 0], dirs[m, 1], 0.0
    for c in range(4):
        j = 0 if c < 2 else 1
        k = 1 - j
        sign = -1.0 if c % 2 == 0 else 1.0
        sm = sign * mu
        for i in range(3):
            g[i] = N[j, i] + sm * T[j, i]
            gs[i] = g[i] * us[i]
        gg = _dotv(gs, gs)
        # _plane_basis
        ng = _normv(gs)
        for i in range(3):
            ghat[i] = gs[i] / ng
        axis = 0
        for i in range(1, 3):
            if abs(ghat[i]) < abs(ghat[axis]):
                axis = i
        ref[:] = 0.0
        ref[axis] = 1.0
        _cross(ghat, ref, e1)
        n1 = _normv(e1)
        for i in range(3):
            e1[i] = e1[i] / n1
        _cross(ghat, e1, e2v)
        for i in range(3):
            for col in range(2):
                bv = e1 if col == 0 else e2v
                vx, vy, om = bv[0] * us[0], bv[1] * us[1], bv[2] * us[2]
                Q[i, 0, col] = vx - om * a[i, 1]
                Q[i, 1, col] = vy + om * a[i, 0]
        for i in range(3):
            x0[i] = gs[i] / gg
        r0 = e2 / gg
        for i in range(3):
            vx, vy, om = x0[0] * us[0], x0[1] * us[1], x0[2] * us[2]
            p0[i, 0] = vx - om * a[i, 1]
            p0[i, 1] = vy + om * a[i, 0]
        # _pivot_start
        beta0, beta1 = 0.0, 0.0
        have = False
        for i in range(3):
            d = Q[i, 0, 0] * Q[i, 1, 1] - Q[i, 0, 1] * Q[i, 1, 0]
            okd = abs(d) > 1e-14
            sd = d if okd else 1.0
            px, py = p0[i, 0], p0[i, 1]
            bx = -(Q[i, 1, 1] * px - Q[i, 0, 1] * py) / sd
            by = -(-Q[i, 1, 0] * px + Q[i, 0, 0] * py) / sd
            w0 = 0.0
            w1 = 0.0
            for m in range(3):
                for r in range(2):
                    u[m, r] = p0[m, r] + (0.0 + (Q[m, r, 0] * bx + Q[m, r, 1] * by))
            for m in range(3):
                speed = math.sqrt((u[m, 0] * u[m, 0] + u[m, 1] * u[m, 1]) + 1e-300)
                cm = (fw[m] / speed) * (1.0 if m != i else 0.0)
                for r in range(2):
                    w0 += (cm * Q[m, r, 0]) * u[m, r]
                    w1 += (cm * Q[m, r, 1]) * u[m, r]
            fx = -(Q[i, 1, 1] * w0 - Q[i, 1, 0] * w1) / sd
            fy = -(-Q[i, 0, 1] * w0 + Q[i, 0, 0] * w1) / sd
            if okd and math.hypot(fx, fy) <= fw[i] and not have:
                beta0, beta1 = bx, by
                have = True
        if has_warm and not have:
            gw = _dotv(g, warm[c])
            if np.isfinite(gw) and abs(gw) > 1e-12:
                for i in range(3):
                    rel[i] = warm[c, i] / gw / us[i] - x0[i]
                beta0, beta1 = _dotv(rel, e1), _dotv(rel, e2v)
                have = True
        if not have:
            gn = _normv(g)
            best_f = np.inf
            best_k = -1
            bc0 = ws[o : o + 36]
            o += 36
            bc1 = ws[o : o + 36]
            o += 36
            for m in range(36):
                gr = _dotv(cand[m], g)
                usable = abs(gr) > 1e-9 * gn
                grd = gr if usable else 1.0
                for i in range(3):
                    rel[i] = cand[m, i] / grd / us[i] - x0[i]
                bc0[m] = _dotv(rel, e1)
                bc1[m] = _dotv(rel, e2v)
                fc = _sum_of_norms(bc0[m], bc1[m], p0, Q, fw, r0, e2) if usable else np.inf
                # np.argmin: the first minimum, or the first NaN.
                if best_k < 0 or (not math.isnan(best_f) and (math.isnan(fc) or fc < best_f)):
                    best_f = fc
                    best_k = m
            beta0, beta1 = bc0[best_k], bc1[best_k]
        b0, b1, conv = _minimise(beta0, beta1, p0, Q, fw, r0, e2, ladder)
        unconverged = unconverged or not conv
        for i in range(3):
            plane[c, i] = ((x0[i] + b0 * e1[i]) + b1 * e2v[i]) * us[i]
        xs = plane[c]
        target = bn[j]
        sigma = target / _dotv(N[j], xs)
        ok = conv and np.isfinite(sigma) and sigma > 0.0
        sg = sigma if ok else 0.0
        for i in range(3):
            xi[i] = xs[i] * sg
        ok = ok and abs(_dotv(N[j], xi) - target) <= tv
        _friction_wrench(xi, a, fw, eps, length, wf)
        lam = -_dotv(wf, g) / _dotv(g, g)
        for i in range(3):
            rel[i] = wf[i] + lam * g[i]
        ok = ok and _normv(rel) <= rtol * (1.0 + fsum)
        vt = _dotv(T[j], xi) - bt[j]
        vn_other = _dotv(N[k], xi) - bn[k]
        ok = ok and (lam >= -tf) and (-sign * vt >= -tv)
        ok = ok and active[j] and ((vn_other >= -tv) or not active[k])
        s = base + c
        valid[s] = ok
        twist[s] = xi
        lam_n[s, j], lam_n[s, k] = lam, 0.0
        lam_t[s, j], lam_t[s, k] = sm * lam, 0.0
    return unconverged


# ---------------------------------------------------------------------------------------------------------
# k = 4 and k = 0.


@kernel
def _solve_k4(
    N: F64,
    T: F64,
    bn: F64,
    bt: F64,
    active: Any,
    a: F64,
    fw: F64,
    mu: float,
    length: float,
    eps: float,
    tf: float,
    tv: float,
    valid: Any,
    twist: F64,
    lam_n: F64,
    lam_t: F64,
    ln_min: F64,
    ln_max: F64,
    force_max: F64,
    s: int,
    ws: F64,
) -> None:
    o = 0  # scratch views into `ws`: one allocation per batch, not per problem
    A = ws[o : o + 4 * 3].reshape((4, 3))
    o += 4 * 3
    A[0], A[1], A[2], A[3] = N[0], T[0], N[1], T[1]
    b = ws[o : o + 4]
    b[0] = bn[0]
    b[1] = bt[0]
    b[2] = bn[1]
    b[3] = bt[1]
    o += 4
    AtA = ws[o : o + 3 * 3].reshape((3, 3))
    o += 3 * 3
    Atb = ws[o : o + 3]
    o += 3
    for i in range(3):
        for jj in range(3):
            AtA[i, jj] = ((A[0, i] * A[0, jj] + A[1, i] * A[1, jj]) + A[2, i] * A[2, jj]) + A[3, i] * A[3, jj]
        Atb[i] = ((A[0, i] * b[0] + A[1, i] * b[1]) + A[2, i] * b[2]) + A[3, i] * b[3]
    xi = ws[o : o + 3]
    o += 3
    det = _solve3_rows(AtA[0], AtA[1], AtA[2], Atb, xi)
    trace = (AtA[0, 0] + AtA[1, 1]) + AtA[2, 2]
    ok = abs(det) > 1e-12 * math.pow(abs(trace), 3.0)
    if not ok:
        xi[:] = 0.0
    r = ws[o : o + 4]
    o += 4
    for kk in range(4):
        r[kk] = _dotv(A[kk], xi) - b[kk]
    ok = ok and math.sqrt((r[0] * r[0] + r[2] * r[2]) + (r[1] * r[1] + r[3] * r[3])) <= tv
    wf = ws[o : o + 3]
    o += 3
    _friction_wrench(xi, a, fw, eps, length, wf)
    for i in range(3):
        wf[i] = -wf[i]
    w_sol = ws[o : o + 3]
    o += 3
    _solve3_rows(AtA[0], AtA[1], AtA[2], wf, w_sol)
    if not ok:
        w_sol[:] = 0.0
    lam_p = ws[o : o + 4]
    o += 4
    for kk in range(4):
        lam_p[kk] = _dotv(A[kk], w_sol)
    c = ws[o : o + 3]
    o += 3
    eta = ws[o : o + 4]
    o += 4
    _cross(A[2], A[3], c)
    eta[0] = _dotv(A[1], c)
    eta[1] = -_dotv(A[0], c)
    _cross(A[1], A[3], c)
    eta[2] = _dotv(A[0], c)
    _cross(A[1], A[2], c)
    eta[3] = -_dotv(A[0], c)
    en = _nmax(math.sqrt((eta[0] * eta[0] + eta[2] * eta[2]) + (eta[1] * eta[1] + eta[3] * eta[3])), 1e-300)
    for kk in range(4):
        eta[kk] = eta[kk] / en
    ca = ws[o : o + 6]
    o += 6
    cc = ws[o : o + 6]
    o += 6
    for q in range(2):
        ln, lt = 2 * q, 2 * q + 1
        ca[3 * q], ca[3 * q + 1], ca[3 * q + 2] = lam_p[ln], mu * lam_p[ln] - lam_p[lt], mu * lam_p[ln] + lam_p[lt]
        cc[3 * q], cc[3 * q + 1], cc[3 * q + 2] = eta[ln], mu * eta[ln] - eta[lt], mu * eta[ln] + eta[lt]
    tau_lo = -np.inf
    tau_hi = np.inf
    for q in range(6):
        flat = abs(cc[q]) <= 1e-12
        bound = -ca[q] / cc[q]
        if not flat and cc[q] > 0.0:
            tau_lo = _nmax(tau_lo, bound)
        if not flat and cc[q] < 0.0:
            tau_hi = _nmin(tau_hi, bound)
        ok = ok and (not flat or ca[q] >= -tf)
    ok = ok and tau_lo <= tau_hi + tf
    tau_lo = tau_lo if ok else 0.0
    tau_hi = _nmax(tau_hi, tau_lo) if ok else 0.0
    tau = _nmin(_nmax(0.0, tau_lo), tau_hi)
    unbounded = math.isinf(tau_lo) or math.isinf(tau_hi)
    for q in range(2):
        ln, lt = 2 * q, 2 * q + 1
        lnv = lam_p[ln] + tau * eta[ln]
        ltv = lam_p[lt] + tau * eta[lt]
        fmax = -np.inf
        lo = np.inf
        hi = -np.inf
        for t in (tau_lo, tau_hi):
            ne = lam_p[ln] + t * eta[ln]
            te = lam_p[lt] + t * eta[lt]
            if not np.isfinite(ne):
                ne = lnv
            if not np.isfinite(te):
                te = ltv
            fmax = _nmax(fmax, math.hypot(ne, te))
            lo = _nmin(lo, ne)
            hi = _nmax(hi, ne)
        moves = abs(eta[ln]) + abs(eta[lt]) > 1e-12
        if unbounded and moves:
            fmax = np.inf
        if unbounded and eta[ln] < 0.0:
            lo = -np.inf
        if unbounded and eta[ln] > 0.0:
            hi = np.inf
        lam_n[s, q] = lnv
        lam_t[s, q] = ltv
        ln_min[s, q] = lo
        ln_max[s, q] = hi
        force_max[s, q] = fmax
    valid[s] = ok and active[0] and active[1]
    twist[s] = xi


# ---------------------------------------------------------------------------------------------------------
# One problem, then a batch.


class Batch(NamedTuple):
    """The problems of a batch as the kernels read them (`ContactProblem`'s arrays, contiguous, B first)."""

    N: F64  # normal rows, (B, 2, 3)
    T: F64  # tangent rows, (B, 2, 3)
    bn: F64  # normal right-hand sides, (B, 2)
    bt: F64  # tangent right-hand sides, (B, 2)
    active: Any  # (B, 2) bool
    a: F64  # support offsets, (B, 3, 2)
    fw: F64  # support friction μ_s w_i, (B, 3)
    mu: F64  # robot–part friction, (B,)
    length: F64  # regulariser length scale, (B,)


class Grids(NamedTuple):
    """The solver's constant grids: the k = 2 scan's tan β, the k = 1 search directions and step ladder."""

    tan_beta: F64
    dirs: F64
    ladder: F64


class Tolerances(NamedTuple):
    """The numerical settings the kernels read (`SolverSettings` and the problem's smoothing)."""

    eps: float  # support-friction smoothing
    max_roots: int
    tf: float  # force slack [N]
    tv: float  # velocity slack [m/s]
    rtol: float  # residual tolerance [N]
    merge_tol: float  # twist merge tolerance [m/s]


class Out(NamedTuple):
    """Every output array of a batch, in the order `solutions_of` takes them (C slots per problem)."""

    valid: Any  # (B, C) bool
    distinct: Any  # (B, C) bool
    twist: F64  # (B, C, 3)
    lam_n: F64  # (B, C, 2)
    lam_t: F64  # (B, C, 2)
    ln_min: F64  # (B, C, 2)
    ln_max: F64  # (B, C, 2)
    force_max: F64  # (B, C, 2)
    plane: F64  # (B, PLANE_SLOTS, 3)
    truncated: Any  # (B,) bool


@kernel
def _solve_one(
    b: int, p: Batch, g: Grids, tol: Tolerances, warm_all: F64, has_warm: bool, out: Out, groups: int, ws: F64
) -> bool:
    # One problem's views, under the names of the equations (the sub-kernels take them one by one).
    N, T, bn, bt, active, a, fw = p.N[b], p.T[b], p.bn[b], p.bt[b], p.active[b], p.a[b], p.fw[b]
    mu, length = p.mu[b], p.length[b]
    tan_beta, dirs, ladder = g.tan_beta, g.dirs, g.ladder
    eps, max_roots, tf, tv, rtol, merge_tol = tol.eps, tol.max_roots, tol.tf, tol.tv, tol.rtol, tol.merge_tol
    warm = warm_all[b]
    valid, distinct, twist, lam_n, lam_t = out.valid[b], out.distinct[b], out.twist[b], out.lam_n[b], out.lam_t[b]
    ln_min, ln_max, force_max, plane = out.ln_min[b], out.ln_max[b], out.force_max[b], out.plane[b]
    C = valid.shape[0]
    R = max_roots + ROOT_SLACK
    if groups & G_K4:
        _solve_k4(
            N, T, bn, bt, active, a, fw, mu, length, eps, tf, tv, valid, twist, lam_n, lam_t, ln_min, ln_max,
            force_max, 0, ws,
        )  # fmt: skip
    if groups & G_K3:
        _solve_k3(N, T, bn, bt, active, a, fw, mu, length, eps, tf, tv, valid, twist, lam_n, lam_t, K3_START, ws)
    trunc = False
    if groups & G_K2:
        trunc = _solve_k2(
            N, T, bn, bt, active, a, fw, mu, length, eps, tan_beta, max_roots, tf, tv, rtol, valid, twist, lam_n,
            lam_t, K2_START, ws,
        )  # fmt: skip
    k1 = K2_START + _K2_PAIRS * R
    unconv = False
    if groups & G_K1:
        unconv = _solve_k1(
            N,
            T,
            bn,
            bt,
            active,
            a,
            fw,
            mu,
            length,
            eps,
            dirs,
            ladder,
            warm,
            has_warm,
            tf,
            tv,
            rtol,
            valid,
            twist,
            lam_n,
            lam_t,
            k1,
            plane,
            ws,
        )
    elif has_warm:
        plane[:] = warm  # numpy's solver hands the warm start back when it does not minimise
    s0 = k1 + PLANE_SLOTS
    if groups & G_K0:
        valid[s0] = ((-bn[0] >= -tv) or not active[0]) and ((-bn[1] >= -tv) or not active[1])
    twist[s0] = 0.0
    lam_n[s0] = 0.0
    lam_t[s0] = 0.0
    # _merge: invalid slots are zero; a valid slot is a duplicate of an earlier valid slot with a close twist.
    # Element loops, not slice assignments: a slice is an array view, and views cost reference counting.
    for s in range(C):
        if not valid[s]:
            for q in range(3):
                twist[s, q] = 0.0
            for q in range(2):
                lam_n[s, q] = 0.0
                lam_t[s, q] = 0.0
                ln_min[s, q] = 0.0
                ln_max[s, q] = 0.0
                force_max[s, q] = 0.0
            distinct[s] = False
            continue
        if s > 0:  # every slot but k = 4's is determinate: a point range, |F| per contact
            for q in range(2):
                ln_min[s, q] = lam_n[s, q]
                ln_max[s, q] = lam_n[s, q]
                force_max[s, q] = math.hypot(lam_n[s, q], lam_t[s, q])
        sx, sy, sw = twist[s, 0], twist[s, 1], twist[s, 2] * length
        mag_s = (abs(sx) + abs(sy)) + abs(sw)
        dup = False
        for e in range(s):
            if not valid[e]:
                continue
            ex, ey, ew = twist[e, 0], twist[e, 1], twist[e, 2] * length
            mag_e = (abs(ex) + abs(ey)) + abs(ew)
            diff = (abs(sx - ex) + abs(sy - ey)) + abs(sw - ew)
            if diff <= merge_tol + 1e-6 * _nmax(mag_s, mag_e):
                dup = True
                break
        distinct[s] = not dup
    return bool(trunc or unconv)


@kernel
def _solve_range(
    lo: int, hi: int, p: Batch, g: Grids, tol: Tolerances, warm: F64, has_warm: bool, out: Out, groups: int
) -> None:
    # One scratch buffer for every problem's temporaries: an allocation per problem costs as much as a mode.
    ws = np.empty(1024 + 4 * 3 * g.tan_beta.shape[0] + 8 * (tol.max_roots + 2))
    for b in range(lo, hi):
        out.truncated[b] = _solve_one(b, p, g, tol, warm, has_warm, out, groups, ws)


@parallel_kernel
def _solve_batch_parallel(
    p: Batch, g: Grids, tol: Tolerances, warm: F64, has_warm: bool, out: Out, groups: int, chunks: int
) -> None:
    B = p.N.shape[0]
    for c in numba.prange(chunks):
        _solve_range(c * B // chunks, (c + 1) * B // chunks, p, g, tol, warm, has_warm, out, groups)


# The entry from Python takes its arrays one by one and packs them here: numba types a tuple argument in Python
# on every call (arrays have a C fast path), and tuples built in Python cost a tenth of the single-problem rate
# (measured on 512 single solves, best of 15: 22.7-24.6k against 25.5-27.6k a second). Inside numba they cost
# nothing (the batched rate is unchanged).
@kernel
def _solve_entry(
    N: F64,
    T: F64,
    bn: F64,
    bt: F64,
    active: Any,
    a: F64,
    fw: F64,
    mu: F64,
    length: F64,
    eps: float,
    tan_beta: F64,
    dirs: F64,
    ladder: F64,
    warm: F64,
    has_warm: bool,
    max_roots: int,
    tf: float,
    tv: float,
    rtol: float,
    merge_tol: float,
    valid: Any,
    distinct: Any,
    twist: F64,
    lam_n: F64,
    lam_t: F64,
    ln_min: F64,
    ln_max: F64,
    force_max: F64,
    plane: F64,
    truncated: Any,
    groups: int,
    chunks: int,
) -> None:
    p = Batch(N, T, bn, bt, active, a, fw, mu, length)
    g = Grids(tan_beta, dirs, ladder)
    tol = Tolerances(eps, max_roots, tf, tv, rtol, merge_tol)
    out = Out(valid, distinct, twist, lam_n, lam_t, ln_min, ln_max, force_max, plane, truncated)
    if chunks > 1:
        _solve_batch_parallel(p, g, tol, warm, has_warm, out, groups, chunks)
    else:
        _solve_range(0, N.shape[0], p, g, tol, warm, has_warm, out, groups)


solve_range_kernel = _solve_range
"""The per-problem solver loop, for kernels that solve a world's problem themselves (`compiled_step`)."""


PARALLEL_MIN_BATCH = 64
"""Batches from this size are split over numba's threads; one world's single problem is not worth a hand-off."""
# numba's default (workqueue) thread pool must not be entered by two threads at once: a second caller (e.g. a
# Dask worker with several threads) solves on its own thread instead.
_POOL = threading.Lock()


class _ForkGuard:
    """numba's workqueue pool is not fork-safe either: a process forked from one whose pool ran (a worker of
    `tandem.compute.work_pool`) solves serially. Remembers the process that first asked."""

    def __init__(self) -> None:
        self.owner_pid: int | None = None

    def usable(self) -> bool:
        if self.owner_pid is None:
            self.owner_pid = os.getpid()
        return self.owner_pid == os.getpid()


_FORK_GUARD = _ForkGuard()


def solve_contacts(
    problem: ContactProblem,
    settings: SolverSettings = DEFAULT_SETTINGS,
    warm_start: F64 | None = None,
    groups: frozenset[ModeGroup] = ALL_GROUPS,
) -> ContactSolutions:
    """`contact_solver_reference.solve_contacts_reference`, compiled: the same solutions, flags and plane minimisers.

    With every group (the default) the slots are numpy's too. With some groups only, the slots keep the full
    layout (the other groups' slots are never valid) where numpy's solver returns just the solved groups'
    slots, in the same order: the solutions, which slot of them is lowest, and their merging (only among the
    solved groups) are the same.
    Each problem is solved by compiled scalar code (`settings.chunk` plays no part); a batch of at least
    `PARALLEL_MIN_BATCH` problems is split over numba's threads, as many as `numba.get_num_threads()` gives this
    thread (the shell sets 1 for work-pool workers: `tandem.compute.process_settings.one_thread_per_process`).
    """
    B = problem.batch
    modes = slot_modes(settings.max_roots_per_mode)
    out = new_outputs(B, modes.shape[0])
    has_warm = warm_start is not None
    warm = np.ascontiguousarray(warm_start, dtype=np.float64) if warm_start is not None else out.plane
    threads = numba.get_num_threads() if B >= PARALLEL_MIN_BATCH else 1
    parallel = threads > 1 and _FORK_GUARD.usable() and _POOL.acquire(blocking=False)
    f64 = np.ascontiguousarray
    try:
        # Flat, in `_solve_entry`'s order: the problem's arrays, the grids, the warm start, the tolerances, the
        # outputs (see `_solve_entry` for why not tuples).
        _solve_entry(
            f64(problem.normal_rows, dtype=np.float64),
            f64(problem.tangent_rows, dtype=np.float64),
            f64(problem.normal_rhs, dtype=np.float64),
            f64(problem.tangent_rhs, dtype=np.float64),
            f64(problem.active, dtype=np.bool_),
            f64(problem.support_offsets, dtype=np.float64),
            f64(problem.support_friction, dtype=np.float64),
            f64(problem.mu_c, dtype=np.float64),
            f64(problem.length_scale_m, dtype=np.float64),
            float(problem.smoothing),
            scan_tangents(settings.scan_points_per_support),
            _DIRS,
            _LADDER_ARR,
            warm,
            has_warm,
            settings.max_roots_per_mode,
            settings.tol_force_N,
            settings.tol_velocity_m_s,
            settings.residual_tol_N,
            settings.merge_tol_m_s,
            *out,
            group_bits(groups),
            min(B, 8 * threads) if parallel else 1,
        )
    finally:
        if parallel:
            _POOL.release()
    return solutions_of(out, modes)


def new_outputs(B: int, C: int) -> Out:
    """Fresh output arrays for `B` problems of `C` slots (zeros; the plane minimisers NaN)."""
    return Out(
        valid=np.zeros((B, C), dtype=np.bool_),
        distinct=np.zeros((B, C), dtype=np.bool_),
        twist=np.zeros((B, C, 3)),
        lam_n=np.zeros((B, C, 2)),
        lam_t=np.zeros((B, C, 2)),
        ln_min=np.zeros((B, C, 2)),
        ln_max=np.zeros((B, C, 2)),
        force_max=np.zeros((B, C, 2)),
        plane=np.full((B, PLANE_SLOTS, 3), np.nan),
        truncated=np.zeros(B, dtype=np.bool_),
    )


def solutions_of(outputs: Out, modes: np.ndarray[Any, np.dtype[np.int8]]) -> ContactSolutions:
    """`ContactSolutions` from the kernels' output arrays (`compiled_step` returns the same `Out`)."""
    valid, distinct, twist, lam_n, lam_t, ln_min, ln_max, force_max, plane, truncated = outputs
    return ContactSolutions(
        valid=valid,
        distinct=distinct,
        twist=twist,
        lambda_n=lam_n,
        lambda_t=lam_t,
        lambda_n_min=ln_min,
        lambda_n_max=ln_max,
        force_max=force_max,
        modes=modes,
        truncated=truncated,
        plane_twists=plane,
    )


@kernel
def _closest(twist: F64, distinct: Any, previous: F64, length: float, slot: Any, out: F64) -> None:
    for b in range(twist.shape[0]):
        best = -1
        best_c = np.inf
        for s in range(twist.shape[1]):
            if not distinct[b, s]:
                continue
            c = (abs(twist[b, s, 0] - previous[b, 0]) + abs(twist[b, s, 1] - previous[b, 1])) + abs(
                (twist[b, s, 2] - previous[b, 2]) * length
            )
            # np.argmin over costs with inf for the non-solutions: the first minimum, or the first NaN.
            if best < 0 or (not math.isnan(best_c) and (math.isnan(c) or c < best_c)):
                best, best_c = s, c
        slot[b] = best
        for q in range(3):
            out[b, q] = twist[b, best, q] if best >= 0 else 0.0


def closest_solution(solutions: ContactSolutions, previous_twist: F64, length_scale_m: float) -> tuple[Any, F64]:
    """Per problem the distinct solution whose twist is closest (scaled L1) to `previous_twist` `(B, 3)`.

    Returns (slot `(B,)`, −1 where no solution exists; twist `(B, 3)`, zero there); ties go to the lower slot.
    """
    B = solutions.twist.shape[0]
    slot = np.empty(B, dtype=np.int64)
    out = np.empty((B, 3))
    _closest(
        np.ascontiguousarray(solutions.twist),
        np.ascontiguousarray(solutions.distinct),
        np.ascontiguousarray(previous_twist, dtype=np.float64),
        float(length_scale_m),
        slot,
        out,
    )
    return slot, out


closest_kernel = _closest
"""`closest_solution`'s loop, for kernels that choose the propagated solution themselves (`compiled_step`)."""
