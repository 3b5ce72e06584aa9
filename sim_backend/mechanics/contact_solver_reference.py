"""The numpy reference of the contact solver (the product runs `compiled_solver.solve_contacts`), bit for bit.

Exact quasi-static two-contact solver by contact-mode enumeration (paper Eqs. 2–7, docs/physics.md §2.3).

Model. Unknowns are the part twist ξ = (v_x, v_y, ω) [m/s, m/s, rad/s; world frame, COM velocity] and, per
robot contact j, the normal and tangential contact forces λ_n,j, λ_t,j [N] along the inward normal n_j
(robot → part) and the tangent t_j = J n_j. With N_j = [n_j, b_j × n_j] and T_j = [t_j, b_j × t_j]
(b_j = contact point − COM) the relative contact velocities are v_n,j = N_j ξ − b_n,j and v_t,j = T_j ξ − b_t,j,
where b_n,j = n_j·v_R,j − gap_j/h and b_t,j = t_j·v_R,j hold the robot velocity (and the time-stepping gap
term). The solution satisfies

    equilibrium      Σ_j (N_jᵀ λ_n,j + T_jᵀ λ_t,j) + w_f(ξ) = 0          (Eq. 3, w_f: support friction)
    normal           0 ≤ v_n,j ⟂ λ_n,j ≥ 0                              (Eq. 5)
    friction         v_t,j = σ⁺ − σ⁻, 0 ≤ σ⁺ ⟂ μ_c λ_n + λ_t ≥ 0,
                                      0 ≤ σ⁻ ⟂ μ_c λ_n − λ_t ≥ 0        (Eqs. 4, 6, 7)

Each contact is in one of four modes (`sep`: λ = 0, v_n ≥ 0; `stick`: v_n = v_t = 0, |λ_t| ≤ μ_c λ_n;
`slp`: v_n = 0, v_t ≥ 0, λ_t = −μ_c λ_n; `sln`: v_n = 0, v_t ≤ 0, λ_t = +μ_c λ_n). For each of the 16 mode
pairs the system is square and is solved exactly:

- k = 3 kinematic rows (stick + slide): ξ from a 3×3 solve, then λ from a 3×3 solve.
- k = 2 (slide + slide, stick + sep): ξ(α) = ξ_p + α z on a line; the scalar condition y·w_f(ξ(α)) = 0
  is scanned on a grid adapted to each support (where the support's velocity turns fastest) so that *all*
  roots are bracketed, then refined by bisection and safeguarded Newton.
- k = 1 (one slide, other sep): the twist minimises the dissipation D on the plane g·ξ = c (a strictly
  convex 2-D problem), solved by damped Newton with an exact test for pivoting about a support.
- k = 0: ξ = 0. k = 4 (stick + stick): consistent only for matching robot velocities; the forces are then a
  one-parameter family λ_p + τ η, reported by its τ-interval.

Every mode pair that passes its inequalities is a solution; duplicates (e.g. `stick` and a slide with v_t = 0)
are merged by twist. "No solution" and "several solutions" are results, never hidden (docs/physics.md decision 2).

Everything is batched over a leading sample axis B; a single problem is a batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64, cross3, dot, solve3_cols, solve3_rows
from sim_backend.mechanics.contact_types import (
    ALL_GROUPS,
    B8,
    DEFAULT_SETTINGS,
    K1_PAIRS,
    K2_PAIRS,
    K3_PAIRS,
    PLANE_STEP_LADDER,
    SEP,
    SLN,
    SLP,
    STICK,
    ContactMode,
    ContactProblem,
    ContactSolutions,
    ModeGroup,
    SolverSettings,
    scan_tangents,
)
from sim_backend.mechanics.support_friction import friction_wrench, support_velocities

# λ_t = slide_sign · μ_c · λ_n for a sliding contact.
_SLIDE_SIGN = {SLP: -1.0, SLN: 1.0}


@dataclass
class _Group:
    """Candidates of one group of mode pairs, `(B, m, ...)`."""

    valid: B8
    twist: F64
    lambda_n: F64
    lambda_t: F64
    lambda_n_min: F64
    lambda_n_max: F64
    force_max: F64
    modes: list[tuple[ContactMode, ContactMode]]


def _determinate(
    valid: B8, twist: F64, lambda_n: F64, lambda_t: F64, modes: list[tuple[ContactMode, ContactMode]]
) -> _Group:
    force = np.hypot(lambda_n, lambda_t)
    return _Group(valid, twist, lambda_n, lambda_t, lambda_n.copy(), lambda_n.copy(), force, modes)


def _norm(x: F64) -> F64:
    return np.sqrt(dot(x, x))


def _pair(first: F64, second: F64, first_is_contact0: NDArray[np.bool_] | bool) -> F64:
    """Stack per-contact values given as (this contact, other contact) into contact order (0, 1)."""
    return np.where(
        np.asarray(first_is_contact0)[..., None],
        np.stack((first, second), axis=-1),
        np.stack((second, first), axis=-1),
    )


# ---------------------------------------------------------------------------------------------------------
# k = 3: one contact sticks, the other slides.


def _solve_k3(p: ContactProblem, s: SolverSettings) -> _Group:
    j = np.array([0, 0, 1, 1])
    k = 1 - j
    sign = np.array([_SLIDE_SIGN[m[1 - jj]] for m, jj in zip(K3_PAIRS, j, strict=True)])
    N, T = p.normal_rows, p.tangent_rows
    Nj, Tj, Nk, Tk = N[:, j], T[:, j], N[:, k], T[:, k]
    mu = p.mu_c[:, None]
    rhs = np.stack((p.normal_rhs[:, j], p.tangent_rhs[:, j], p.normal_rhs[:, k]), axis=-1)
    xi, det = solve3_rows(Nj, Tj, Nk, rhs)
    ok = np.abs(det) > 1e-12 * _norm(Nj) * _norm(Tj) * _norm(Nk)
    xi = np.where(ok[..., None], xi, 0.0)
    wf = friction_wrench(
        xi, p.support_offsets[:, None], p.support_friction[:, None], p.smoothing, p.length_scale_m[:, None]
    )
    gk = Nk + (sign * mu)[..., None] * Tk
    lam, detg = solve3_cols(Nj, Tj, gk, -wf)
    ok &= np.abs(detg) > 1e-12 * _norm(Nj) * _norm(Tj) * _norm(gk)
    lam = np.where(ok[..., None], lam, 0.0)
    ln_j, lt_j, ln_k = lam[..., 0], lam[..., 1], lam[..., 2]
    lt_k = sign * mu * ln_k
    vt_k = dot(Tk, xi) - p.tangent_rhs[:, k]
    ok &= (ln_j >= -s.tol_force_N) & (np.abs(lt_j) <= mu * ln_j + s.tol_force_N)
    ok &= (ln_k >= -s.tol_force_N) & (-sign * vt_k >= -s.tol_velocity_m_s)
    ok &= p.active[:, j] & p.active[:, k]
    j0 = j == 0
    return _determinate(ok, xi, _pair(ln_j, ln_k, j0), _pair(lt_j, lt_k, j0), list(K3_PAIRS))


# ---------------------------------------------------------------------------------------------------------
# k = 2: a line of twists; all roots of a scalar equation along it.


@dataclass(frozen=True)
class _Line:
    """h(α) = Σ_i (e_i + f_i α)/sqrt(q0_i + 2 q1_i α + q2_i α²) along ξ(α) = ξ_p + α z; each field `(..., 3)`.

    With u_i(α) = p_i + α q_i the velocity of support i and c_i = μ_s w_i M_i y, h(α) = −y·w_f(ξ(α)) is
    Σ_i c_i·u_i/s_i plus the regulariser's term (`support_friction`); the regulariser also sets the scan's
    finest scale.
    """

    e: F64
    f: F64
    q0: F64
    q1: F64
    q2: F64


def _line(xi_p: F64, z: F64, y: F64, a: F64, fw: F64, eps: float, length: F64) -> _Line:
    pv = support_velocities(xi_p, a)
    qv = support_velocities(z, a)
    cv = fw[..., None] * support_velocities(y, a)
    lam = np.stack((np.ones_like(length), np.ones_like(length), length * length), axis=-1)  # Λ = diag(1, 1, L²)
    e2 = eps * eps
    return _Line(
        e=np.sum(cv * pv, axis=-1) + e2 * fw * dot(y, lam * xi_p)[..., None],
        f=np.sum(cv * qv, axis=-1) + e2 * fw * dot(y, lam * z)[..., None],
        q0=np.sum(pv * pv, axis=-1) + e2 * dot(xi_p, lam * xi_p)[..., None],
        q1=np.sum(pv * qv, axis=-1) + e2 * dot(xi_p, lam * z)[..., None],
        q2=np.sum(qv * qv, axis=-1) + e2 * dot(z, lam * z)[..., None],
    )


def _h(alpha: F64, ln: _Line) -> F64:
    """h at `alpha` `(..., P)`."""
    # In-place arithmetic: this runs on the whole scan grid, where temporaries dominate the cost.
    h = np.zeros_like(alpha)
    s2 = np.empty_like(alpha)
    num = np.empty_like(alpha)
    for i in range(3):
        np.multiply(ln.q2[..., i, None], alpha, out=s2)
        s2 += 2.0 * ln.q1[..., i, None]
        s2 *= alpha
        s2 += ln.q0[..., i, None]
        np.sqrt(s2, out=s2)
        np.multiply(ln.f[..., i, None], alpha, out=num)
        num += ln.e[..., i, None]
        num /= s2
        h += num
    return h


def _h_dh(alpha: F64, ln: _Line) -> tuple[F64, F64]:
    """h and dh/dα at `alpha` `(..., P)`."""
    h = np.zeros_like(alpha)
    dh = np.zeros_like(alpha)
    for i in range(3):
        f = ln.f[..., i, None]
        num = ln.e[..., i, None] + f * alpha
        slope = ln.q1[..., i, None] + ln.q2[..., i, None] * alpha
        s2 = ln.q0[..., i, None] + alpha * (ln.q1[..., i, None] + slope)
        inv_s = 1.0 / np.sqrt(s2)
        h += num * inv_s
        dh += (f - num * slope / s2) * inv_s
    return h, dh


def _scan_grid(ln: _Line, per_support: int) -> F64:
    """Sorted scan abscissae, `(..., 3·per_support)`.

    Along the line, support i's velocity direction turns through π, fastest near α*_i = −q1/q2 (its closest
    approach to zero velocity) on the length scale ρ_i = sqrt(q0 q2 − q1²)/q2. Points α*_i + ρ_i tan β on a
    uniform β grid step each support's direction by at most π/per_support, so no term of h changes much
    between neighbours, whatever the scale of the problem.
    """
    q2 = np.where(ln.q2 > 0.0, ln.q2, 1.0)
    centre = np.where(ln.q2 > 0.0, -ln.q1 / q2, 0.0)
    width = np.where(ln.q2 > 0.0, np.sqrt(np.maximum(ln.q0 * q2 - ln.q1 * ln.q1, 0.0)) / q2, 1.0)
    width = np.maximum(width, 1e-15 * (1.0 + np.abs(centre)))
    grid = centre[..., None] + width[..., None] * scan_tangents(per_support)
    return np.sort(grid.reshape((*grid.shape[:-2], -1)), axis=-1)


def _golden_extremum(lo: F64, hi: F64, sgn: F64, ln: _Line, iterations: int = 30) -> F64:
    """The point of [lo, hi] where sgn·h is smallest (golden-section search; h is unimodal there)."""
    inv_phi = 0.5 * (np.sqrt(5.0) - 1.0)
    c = hi - inv_phi * (hi - lo)
    d = lo + inv_phi * (hi - lo)
    fc = sgn * _h(c, ln)
    fd = sgn * _h(d, ln)
    for _ in range(iterations):
        left = fc < fd  # the minimum lies in [lo, d]
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        c_new = np.where(left, hi - inv_phi * (hi - lo), d)
        d_new = np.where(left, c, lo + inv_phi * (hi - lo))
        fx = sgn * _h(np.where(left, c_new, d_new), ln)
        fc, fd = np.where(left, fx, fd), np.where(left, fc, fx)
        c, d = c_new, d_new
    return 0.5 * (lo + hi)


def _root_brackets(grid: F64, ln: _Line, ok: B8, max_roots: int) -> tuple[F64, F64, F64, B8, B8]:
    """Brackets [lo, hi] around every sign change of h, `(..., R)`, with h(lo), slot validity and truncation.

    Besides the sign changes between grid points, a grid point where |h| has a local minimum without a sign
    change may sit next to a pair of close roots: the extremum of h over its two neighbouring intervals is
    located and, if h changes sign there, the pair is bracketed too.
    """
    hg = _h(grid, ln)
    neg = np.signbit(hg)
    change = (neg[..., :-1] != neg[..., 1:]) & ok[..., None]
    n_change = np.sum(change, axis=-1)
    order = np.argsort(~change, axis=-1, kind="stable")[..., :max_roots]
    lo_list = [np.take_along_axis(grid, order, axis=-1)]
    hi_list = [np.take_along_axis(grid, order + 1, axis=-1)]
    hlo_list = [np.take_along_axis(hg, order, axis=-1)]
    slot_list = [np.arange(max_roots) < n_change[..., None]]
    ah = np.abs(hg)
    dip = (ah[..., 1:-1] < ah[..., :-2]) & (ah[..., 1:-1] < ah[..., 2:])
    dip &= (neg[..., 1:-1] == neg[..., :-2]) & (neg[..., 1:-1] == neg[..., 2:]) & ok[..., None]
    n_dip = np.sum(dip, axis=-1)
    truncated = n_change > max_roots
    # Two more slots per mode, for one hidden pair; searched only when a chunk has a dip (shapes stay fixed).
    k = np.argmax(dip, axis=-1)[..., None] + 1
    a = np.take_along_axis(grid, k - 1, axis=-1)
    b = np.take_along_axis(grid, k + 1, axis=-1)
    ha = np.take_along_axis(hg, k - 1, axis=-1)
    xe, he, pair = a.copy(), ha.copy(), np.zeros_like(a, dtype=bool)
    where = np.nonzero(n_dip > 0)
    if where[0].size:
        sub = _Line(*(getattr(ln, f)[where] for f in ("e", "f", "q0", "q1", "q2")))
        sgn = np.where(np.signbit(ha[where]), -1.0, 1.0)
        x_sub = _golden_extremum(a[where], b[where], sgn, sub)
        h_sub = _h(x_sub, sub)
        xe[where], he[where] = x_sub, h_sub
        pair[where] = np.signbit(h_sub) != np.signbit(ha[where])
        truncated |= (n_dip > 1) & pair[..., 0]
    lo_list += [a, xe]
    hi_list += [xe, b]
    hlo_list += [ha, he]
    slot_list += [pair, pair]
    return (
        np.concatenate(lo_list, axis=-1),
        np.concatenate(hi_list, axis=-1),
        np.concatenate(hlo_list, axis=-1),
        np.concatenate(slot_list, axis=-1),
        truncated,
    )


def _refine_roots(lo: F64, hi: F64, hlo: F64, ln: _Line, bisections: int = 6, newton: int = 8) -> F64:
    """Roots of h inside sign-change brackets [lo, hi], `(..., R)`: bisection, then safeguarded Newton."""
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        hm = _h(mid, ln)
        same = np.signbit(hm) == np.signbit(hlo)
        lo = np.where(same, mid, lo)
        hlo = np.where(same, hm, hlo)
        hi = np.where(same, hi, mid)
    x = 0.5 * (lo + hi)
    best = x
    best_h = np.full_like(x, np.inf)
    for _ in range(newton):
        hx, dhx = _h_dh(x, ln)
        better = np.abs(hx) < best_h
        best = np.where(better, x, best)
        best_h = np.where(better, np.abs(hx), best_h)
        same = np.signbit(hx) == np.signbit(hlo)
        lo = np.where(same, x, lo)
        hlo = np.where(same, hx, hlo)
        hi = np.where(same, hi, x)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = x - hx / dhx
        inside = np.isfinite(step) & (step >= lo) & (step <= hi)
        x = np.where(inside, step, 0.5 * (lo + hi))
    return best


def _solve_k2(p: ContactProblem, s: SolverSettings) -> tuple[_Group, B8]:
    N, T = p.normal_rows, p.tangent_rows
    bn, bt = p.normal_rhs, p.tangent_rhs
    mu = p.mu_c[:, None]
    rows0, rows1, rhs0, rhs1, cols0, cols1 = [], [], [], [], [], []
    for m in K2_PAIRS:
        if m[0] != STICK and m[1] != STICK:  # slide + slide
            rows0.append(N[:, 0])
            rows1.append(N[:, 1])
            rhs0.append(bn[:, 0])
            rhs1.append(bn[:, 1])
            cols0.append(N[:, 0] + _SLIDE_SIGN[m[0]] * mu * T[:, 0])
            cols1.append(N[:, 1] + _SLIDE_SIGN[m[1]] * mu * T[:, 1])
        else:  # stick + sep
            j = 0 if m[0] == STICK else 1
            rows0.append(N[:, j])
            rows1.append(T[:, j])
            rhs0.append(bn[:, j])
            rhs1.append(bt[:, j])
            cols0.append(N[:, j])
            cols1.append(T[:, j])
    R0, R1 = np.stack(rows0, axis=1), np.stack(rows1, axis=1)  # (B, 6, 3)
    G0, G1 = np.stack(cols0, axis=1), np.stack(cols1, axis=1)
    b0, b1 = np.stack(rhs0, axis=1), np.stack(rhs1, axis=1)

    z = cross3(R0, R1)
    zn = _norm(z)
    ok = zn > 1e-12 * _norm(R0) * _norm(R1)
    z = z / np.where(ok, zn, 1.0)[..., None]
    g00, g01, g11 = dot(R0, R0), dot(R0, R1), dot(R1, R1)
    gram_det = np.where(ok, g00 * g11 - g01 * g01, 1.0)
    c0 = (g11 * b0 - g01 * b1) / gram_det
    c1 = (g00 * b1 - g01 * b0) / gram_det
    xi_p = c0[..., None] * R0 + c1[..., None] * R1
    y = cross3(G0, G1)
    yy = dot(y, y)
    ok &= np.sqrt(yy) > 1e-12 * _norm(G0) * _norm(G1)
    yy = np.where(ok, yy, 1.0)

    a = p.support_offsets[:, None]
    fw = p.support_friction[:, None]
    eps = p.smoothing
    length = p.length_scale_m[:, None]
    ln = _line(xi_p, z, y, a, fw, eps, length)
    grid = _scan_grid(ln, s.scan_points_per_support)
    lo, hi, hlo, slot_ok, truncated = _root_brackets(grid, ln, ok, s.max_roots_per_mode)
    truncated = np.any(truncated, axis=-1)
    alpha = _refine_roots(lo, hi, hlo, ln)
    R = alpha.shape[-1]

    xi = xi_p[..., None, :] + alpha[..., None] * z[..., None, :]  # (B, 6, R, 3)
    wf = friction_wrench(xi, a[:, :, None], fw[:, :, None], eps, length[..., None])
    G0r, G1r, yr = G0[..., None, :], G1[..., None, :], y[..., None, :]
    lam0 = -dot(cross3(wf, G1r), yr) / yy[..., None]
    lam1 = -dot(cross3(G0r, wf), yr) / yy[..., None]
    resid = wf + lam0[..., None] * G0r + lam1[..., None] * G1r
    valid = slot_ok & ok[..., None] & (_norm(resid) <= s.residual_tol_N * (1.0 + np.sum(fw, axis=-1))[..., None])

    B = p.batch
    lam_n = np.zeros((B, len(K2_PAIRS), R, 2))
    lam_t = np.zeros((B, len(K2_PAIRS), R, 2))
    tf, tv = s.tol_force_N, s.tol_velocity_m_s
    muR = p.mu_c[:, None]
    for mi, m in enumerate(K2_PAIRS):
        l0, l1 = lam0[:, mi], lam1[:, mi]
        xm = xi[:, mi]
        if m[0] != STICK and m[1] != STICK:
            s0, s1 = _SLIDE_SIGN[m[0]], _SLIDE_SIGN[m[1]]
            vt0 = dot(T[:, None, 0], xm) - bt[:, None, 0]
            vt1 = dot(T[:, None, 1], xm) - bt[:, None, 1]
            cond = (l0 >= -tf) & (l1 >= -tf) & (-s0 * vt0 >= -tv) & (-s1 * vt1 >= -tv)
            cond &= (p.active[:, 0] & p.active[:, 1])[:, None]
            lam_n[:, mi, :, 0], lam_n[:, mi, :, 1] = l0, l1
            lam_t[:, mi, :, 0], lam_t[:, mi, :, 1] = s0 * muR * l0, s1 * muR * l1
        else:
            j = 0 if m[0] == STICK else 1
            k = 1 - j
            vn_k = dot(N[:, None, k], xm) - bn[:, None, k]
            cond = (l0 >= -tf) & (np.abs(l1) <= muR * l0 + tf)
            cond &= p.active[:, j, None] & ((vn_k >= -tv) | ~p.active[:, k, None])
            lam_n[:, mi, :, j] = l0
            lam_t[:, mi, :, j] = l1
        valid[:, mi] &= cond
    modes = [m for m in K2_PAIRS for _ in range(R)]
    group = _determinate(
        valid.reshape(B, -1),
        xi.reshape(B, -1, 3),
        lam_n.reshape(B, -1, 2),
        lam_t.reshape(B, -1, 2),
        modes,
    )
    return group, truncated


# ---------------------------------------------------------------------------------------------------------
# k = 1: one sliding contact; the twist minimises dissipation on a plane.


def _plane_basis(gs: F64) -> tuple[F64, F64]:
    """Two unit vectors spanning the plane orthogonal to `gs` `(..., 3)`."""
    ghat = gs / _norm(gs)[..., None]
    axis = np.argmin(np.abs(ghat), axis=-1)
    ref = np.zeros_like(ghat)
    np.put_along_axis(ref, axis[..., None], 1.0, axis=-1)
    e1 = cross3(ghat, ref)
    e1 = e1 / _norm(e1)[..., None]
    e2 = cross3(ghat, e1)
    return e1, e2


def snorm_of(v: F64) -> F64:
    """Euclidean norms of the rows of `v`."""
    return cast(F64, np.sqrt(np.sum(v * v, axis=-1)))


def _sum_of_norms(beta: F64, p0: F64, Q: F64, fw: F64, r0: F64, e2: float) -> F64:
    """f(β) = Σ_i fw_i sqrt(|p0_i + Q_i β|² + r0 + ε²|β|²) for β `(..., K, 2)`.

    p0 `(..., 3, 2)`, Q `(..., 3, 2, 2)`, fw `(..., 3)`, r0 = ε²|x̃0|² `(...)`: the regularised dissipation on
    the plane (x̃0 ⟂ the orthonormal plane basis, so |ξ̃|² = |x̃0|² + |β|²).
    """
    b0 = beta[..., 0]
    b1 = beta[..., 1]
    base = r0[..., None] + e2 * (b0 * b0 + b1 * b1)
    total = np.zeros_like(b0)
    for i in range(3):
        ux = p0[..., i, 0, None] + Q[..., i, 0, 0, None] * b0 + Q[..., i, 0, 1, None] * b1
        uy = p0[..., i, 1, None] + Q[..., i, 1, 0, None] * b0 + Q[..., i, 1, 1, None] * b1
        ux *= ux
        uy *= uy
        ux += uy
        ux += base
        total += fw[..., i, None] * np.sqrt(ux)
    return total


def _newton_pieces(beta: F64, p0: F64, Q: F64, fw: F64, r0: F64, e2: float) -> tuple[F64, F64, F64]:
    """f, ∇f `(M, 2)` and the Hessian `(M, 2, 2)` of `_sum_of_norms` at β `(M, 2)`."""
    b0 = beta[:, None, 0]
    b1 = beta[:, None, 1]
    q00, q01, q10, q11 = Q[..., 0, 0], Q[..., 0, 1], Q[..., 1, 0], Q[..., 1, 1]
    ux = p0[..., 0] + q00 * b0 + q01 * b1
    uy = p0[..., 1] + q10 * b0 + q11 * b1
    s2 = ux * ux + uy * uy + r0[:, None] + e2 * (b0 * b0 + b1 * b1)
    s = np.sqrt(s2)
    w_s = fw / s
    f = np.sum(fw * s, axis=-1)
    # ∂s/∂β = (Qᵀ u + ε² β)/s; ∂²s/∂β² = (QᵀQ + ε² I)/s − (Qᵀu + ε²β)(Qᵀu + ε²β)ᵀ/s³.
    qu0 = q00 * ux + q10 * uy + e2 * b0
    qu1 = q01 * ux + q11 * uy + e2 * b1
    g0 = np.sum(w_s * qu0, axis=-1)
    g1 = np.sum(w_s * qu1, axis=-1)
    w_s3 = w_s / s2
    h00 = np.sum(w_s * (q00 * q00 + q10 * q10 + e2) - w_s3 * qu0 * qu0, axis=-1)
    h01 = np.sum(w_s * (q00 * q01 + q10 * q11) - w_s3 * qu0 * qu1, axis=-1)
    h11 = np.sum(w_s * (q01 * q01 + q11 * q11 + e2) - w_s3 * qu1 * qu1, axis=-1)
    grad = np.stack((g0, g1), axis=-1)
    hess = np.stack((np.stack((h00, h01), axis=-1), np.stack((h01, h11), axis=-1)), axis=-2)
    return f, grad, hess


def _minimise_on_plane(beta: F64, p0: F64, Q: F64, fw: F64, r0: F64, e2: float, iterations: int = 80) -> tuple[F64, B8]:
    """Damped Newton on the strictly convex f(β) from `beta` `(..., 2)`; returns (β*, converged).

    Converged means the gradient vanished (|∇f| ≤ 1e-12 Σ fw), never merely that a step could not be found.
    Near a support pivot f is very stiff and, close to the minimum, its decrease falls below floating-point
    resolution, so an Armijo test on f alone stalls: where the predicted decrease is below that resolution the
    Newton step is taken whole (Newton's own quadratic convergence governs there).
    Problems leave the working set as they converge, so a few slow ones do not cost the whole batch.
    """
    lead = beta.shape[:-1]
    beta = beta.reshape(-1, 2).copy()
    p0 = np.broadcast_to(p0, lead + p0.shape[-2:]).reshape(-1, 3, 2)
    Q = np.broadcast_to(Q, lead + Q.shape[-3:]).reshape(-1, 3, 2, 2)
    fw = np.broadcast_to(fw, (*lead, 3)).reshape(-1, 3)
    r0 = np.broadcast_to(r0, lead).reshape(-1)
    converged = np.zeros(beta.shape[0], dtype=bool)
    work = np.arange(beta.shape[0])
    for _ in range(iterations):
        if work.size == 0:
            break
        b, P, q, w, r = beta[work], p0[work], Q[work], fw[work], r0[work]
        f0, grad, H = _newton_pieces(b, P, q, w, r, e2)
        scale = np.sum(w, axis=-1)
        det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] ** 2
        good = (det > 0.0) & (H[:, 0, 0] > 0.0)
        safe = np.where(good, det, 1.0)
        nx = -(H[:, 1, 1] * grad[:, 0] - H[:, 0, 1] * grad[:, 1]) / safe
        ny = -(-H[:, 0, 1] * grad[:, 0] + H[:, 0, 0] * grad[:, 1]) / safe
        step = np.where(good[:, None], np.stack((nx, ny), axis=-1), -grad / scale[:, None])
        # Converged: the gradient vanished, or the Newton step is at machine precision of β.
        gnorm = np.sqrt(np.sum(grad * grad, axis=-1))
        snorm = np.sqrt(np.sum(step * step, axis=-1))
        bnorm = np.sqrt(np.sum(b * b, axis=-1))
        done = (gnorm <= 1e-12 * scale) | (good & (snorm <= 1e-13 * (1.0 + bnorm)))
        converged[work[done]] = True
        keep = ~done
        work, b, P, q, w, r = work[keep], b[keep], P[keep], q[keep], w[keep], r[keep]
        f0, grad, scale, step, good = f0[keep], grad[keep], scale[keep], step[keep], good[keep]
        if work.size == 0:
            break
        gstep = np.sum(grad * step, axis=-1)
        # Backtracking: most problems take the full Newton step; the rest try a ladder of shorter steps at once.
        trial = b + step
        ft = _sum_of_norms(trial[:, None, :], P, q, w, r, e2)[:, 0]
        resolved = -gstep > 1e-13 * f0
        t = np.ones(work.size)
        pending = np.flatnonzero((ft > f0 + 1e-4 * gstep) & resolved & good)
        if pending.size:
            ladder = PLANE_STEP_LADDER[None, :]
            trial_p = b[pending, None, :] + ladder[..., None] * step[pending, None, :]
            ft_p = _sum_of_norms(trial_p, P[pending], q[pending], w[pending], r[pending], e2)
            armijo = ft_p <= f0[pending, None] + 1e-4 * ladder * gstep[pending, None]
            t[pending] = np.where(np.any(armijo, axis=-1), PLANE_STEP_LADDER[np.argmax(armijo, axis=-1)], 0.0)
            # Where not even a tiny Newton step decreases f, fall back to a steepest-descent ladder.
            stuck = pending[t[pending] == 0.0]
            if stuck.size:
                down = (
                    -grad[stuck]
                    * (snorm_of(step[stuck]) / np.maximum(np.sqrt(np.sum(grad[stuck] ** 2, -1)), 1e-300))[:, None]
                )
                trial_s = b[stuck, None, :] + ladder[..., None] * down[:, None, :]
                ft_s = _sum_of_norms(trial_s, P[stuck], q[stuck], w[stuck], r[stuck], e2)
                ok_s = ft_s < f0[stuck, None]
                pick = np.argmax(ok_s, axis=-1)
                step[stuck] = down
                t[stuck] = np.where(np.any(ok_s, axis=-1), PLANE_STEP_LADDER[pick], 0.0)
        beta[work] = b + t[:, None] * step
    return beta.reshape((*lead, 2)), converged.reshape(lead)


def _solve_k1(p: ContactProblem, s: SolverSettings, warm_start: F64 | None) -> tuple[_Group, F64, B8]:
    """Single sliding contact j (sign ±), other contact separating: 4 mode pairs.

    With g = N_j ± μ_c T_j the wrench of a unit normal force, equilibrium reads ∇D(ξ) = λ g, i.e. ξ minimises
    D on a plane g·ξ = c. The minimiser ξ* on g·ξ = 1 is scaled to meet N_j ξ = b_n,j.

    Returns:
        The candidates, the plane minimisers ξ* `(B, 4, 3)` (warm start for the next, nearby problem) and
        `(B,)` whether a minimisation failed to converge (its mode's solution may be missing).
    """
    j = np.array([0, 0, 1, 1])
    k = 1 - j
    sign = np.array([_SLIDE_SIGN[m[jj]] for m, jj in zip(K1_PAIRS, j, strict=True)])
    N, T = p.normal_rows, p.tangent_rows
    mu = p.mu_c[:, None]
    g = N[:, j] + (sign * mu)[..., None] * T[:, j]  # (B, 4, 3)
    a = p.support_offsets[:, None]  # (B, 1, 3, 2)
    fw = np.broadcast_to(p.support_friction[:, None], (*g.shape[:-1], 3))
    eps = p.smoothing
    e2 = eps * eps
    length = p.length_scale_m[:, None]  # (B, 1)
    # Work in scaled twists ξ̃ = (v_x, v_y, L ω): the regulariser's norm, and a well-conditioned 2-D Newton.
    unscale = np.stack((np.ones_like(length), np.ones_like(length), 1.0 / length), axis=-1)  # ξ = ξ̃ * unscale
    gs = g * unscale
    gg = dot(gs, gs)
    e1, e2v = _plane_basis(gs)
    Q = np.stack((support_velocities(e1 * unscale, a), support_velocities(e2v * unscale, a)), axis=-1)
    # On the plane g·ξ = 1 the closest point to 0 is x̃0 = g̃/|g̃|², so |ξ̃|² = 1/|g̃|² + |β|².
    x0 = gs / gg[..., None]
    r0 = e2 / gg
    p0 = support_velocities(x0 * unscale, a)

    def to_xi(beta: F64) -> F64:
        return cast(F64, (x0 + beta[..., 0:1] * e1 + beta[..., 1:2] * e2v) * unscale)

    beta0, have = _pivot_start(p0, Q, fw)
    if warm_start is not None:
        gw = dot(g, warm_start)
        usable = ~have & np.isfinite(gw) & (np.abs(gw) > 1e-12)
        rel = warm_start / np.where(usable, gw, 1.0)[..., None] / unscale - x0
        beta0 = np.where(usable[..., None], np.stack((dot(rel, e1), dot(rel, e2v)), axis=-1), beta0)
        have |= usable
    if not np.all(have):
        cold = _candidate_start(p0, Q, fw, r0, e2, g, x0, e1, e2v, unscale, p.support_offsets, length)
        beta0 = np.where(have[..., None], beta0, cold)
    beta, ok = _minimise_on_plane(beta0, p0, Q, fw, r0, e2)
    unconverged = ~ok
    xi_star = to_xi(beta)
    # D is exactly 1-homogeneous, so the plane solution scaled to meet the normal row solves the mode.
    target = p.normal_rhs[:, j]
    Nj = N[:, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = target / dot(Nj, xi_star)
    ok &= np.isfinite(sigma) & (sigma > 0.0)
    xi = xi_star * np.where(ok, sigma, 0.0)[..., None]
    ok &= np.abs(dot(Nj, xi) - target) <= s.tol_velocity_m_s
    wf = friction_wrench(xi, a, fw, eps, length)
    lam = -dot(wf, g) / dot(g, g)
    ok &= _norm(wf + lam[..., None] * g) <= s.residual_tol_N * (1.0 + np.sum(fw, axis=-1))
    vt = dot(T[:, j], xi) - p.tangent_rhs[:, j]
    vn_other = dot(N[:, k], xi) - p.normal_rhs[:, k]
    ok &= (lam >= -s.tol_force_N) & (-sign * vt >= -s.tol_velocity_m_s)
    ok &= p.active[:, j] & ((vn_other >= -s.tol_velocity_m_s) | ~p.active[:, k])
    zero = np.zeros_like(lam)
    j0 = j == 0
    group = _determinate(ok, xi, _pair(lam, zero, j0), _pair(sign * mu * lam, zero, j0), list(K1_PAIRS))
    return group, xi_star, np.any(unconverged, axis=-1)


def _pivot_start(p0: F64, Q: F64, fw: F64) -> tuple[F64, B8]:
    """The exact minimiser where it is a pivot about a support, and where that is so.

    A pivot about support i (u_i = 0) is the minimiser iff the other supports' gradient can be balanced by a
    friction force at support i within its disk: |Q_i⁻ᵀ w_o| ≤ μ_s w_i.
    """
    best = np.zeros((*p0.shape[:-2], 2))
    found = np.zeros(p0.shape[:-2], dtype=bool)
    for i in range(3):
        Qi = Q[..., i, :, :]
        det = Qi[..., 0, 0] * Qi[..., 1, 1] - Qi[..., 0, 1] * Qi[..., 1, 0]
        okd = np.abs(det) > 1e-14
        sd = np.where(okd, det, 1.0)
        px, py = p0[..., i, 0], p0[..., i, 1]
        bx = -(Qi[..., 1, 1] * px - Qi[..., 0, 1] * py) / sd
        by = -(-Qi[..., 1, 0] * px + Qi[..., 0, 0] * py) / sd
        beta_i = np.stack((bx, by), axis=-1)
        u = p0 + np.einsum("...ikl,...l->...ik", Q, beta_i)
        speed = np.sqrt(np.sum(u * u, axis=-1) + 1e-300)
        others = np.arange(3) != i
        w_o = np.einsum("...i,...ikl,...ik->...l", (fw / speed) * others, Q, u)
        fx = -(Qi[..., 1, 1] * w_o[..., 0] - Qi[..., 1, 0] * w_o[..., 1]) / sd
        fy = -(-Qi[..., 0, 1] * w_o[..., 0] + Qi[..., 0, 0] * w_o[..., 1]) / sd
        optimal = okd & (np.hypot(fx, fy) <= fw[..., i]) & ~found
        best = np.where(optimal[..., None], beta_i, best)
        found |= optimal
    return best, found


def _candidate_start(
    p0: F64,
    Q: F64,
    fw: F64,
    r0: F64,
    e2: float,
    g: F64,
    x0: F64,
    basis1: F64,
    basis2: F64,
    unscale: F64,
    offsets: F64,
    length: F64,
) -> F64:
    """Cold start: the lowest-dissipation twist of a fixed set of rotations and translations, on the plane."""
    cand = _candidate_twists(offsets, length)  # (B, K, 3) raw twists
    gr = np.einsum("...kc,...c->...k", cand[:, None], g)  # (B, 4, K)
    usable = np.abs(gr) > 1e-9 * _norm(g)[..., None]
    xi_c = cand[:, None] / np.where(usable, gr, 1.0)[..., None]
    rel = xi_c / unscale[..., None, :] - x0[..., None, :]
    beta_c = np.stack((dot(rel, basis1[..., None, :]), dot(rel, basis2[..., None, :])), axis=-1)
    f_c = np.where(usable, _sum_of_norms(beta_c, p0, Q, fw, r0, e2), np.inf)
    pick = np.argmin(f_c, axis=-1)
    return np.take_along_axis(beta_c, pick[..., None, None], axis=-2)[..., 0, :]


def _candidate_twists(offsets: F64, length: F64) -> F64:
    """Rotations about the supports, the COM and rings of points, and translations: `(B, K, 3)` twists."""
    ang = np.arange(8) * (np.pi / 4.0)
    dirs = np.stack((np.cos(ang), np.sin(ang)), axis=-1)
    B = offsets.shape[0]
    rings = [np.zeros((B, 1, 2)), offsets]
    for radius in (0.5, 1.5, 4.0):
        rings.append(np.broadcast_to(radius * length[:, None, :] * dirs, (B, 8, 2)))
    centres = np.concatenate(rings, axis=1)
    # Rotation about point c: v = −ω J c = (c_y, −c_x) for ω = 1.
    rot = np.concatenate((centres[..., 1:2], -centres[..., 0:1], np.ones((*centres.shape[:-1], 1))), axis=-1)
    trans = np.broadcast_to(np.concatenate((dirs, np.zeros((8, 1))), axis=-1), (B, 8, 3))
    return np.concatenate((rot, trans), axis=1)


# ---------------------------------------------------------------------------------------------------------
# k = 0 and k = 4.


def _solve_k0(p: ContactProblem, s: SolverSettings) -> _Group:
    B = p.batch
    ok = np.all((-p.normal_rhs >= -s.tol_velocity_m_s) | ~p.active, axis=-1)
    z2 = np.zeros((B, 1, 2))
    return _determinate(ok[:, None], np.zeros((B, 1, 3)), z2, z2.copy(), [(SEP, SEP)])


def _solve_k4(p: ContactProblem, s: SolverSettings) -> _Group:
    N, T = p.normal_rows, p.tangent_rows
    A = np.stack((N[:, 0], T[:, 0], N[:, 1], T[:, 1]), axis=1)  # (B, 4, 3)
    b = np.stack((p.normal_rhs[:, 0], p.tangent_rhs[:, 0], p.normal_rhs[:, 1], p.tangent_rhs[:, 1]), axis=1)
    AtA = np.einsum("bki,bkj->bij", A, A)
    Atb = np.einsum("bki,bk->bi", A, b)
    xi, det = solve3_rows(AtA[:, 0], AtA[:, 1], AtA[:, 2], Atb)
    ok = np.abs(det) > 1e-12 * np.abs(np.trace(AtA, axis1=1, axis2=2)) ** 3
    xi = np.where(ok[:, None], xi, 0.0)
    ok &= _norm(np.einsum("bki,bi->bk", A, xi) - b) <= s.tol_velocity_m_s
    wf = friction_wrench(xi, p.support_offsets, p.support_friction, p.smoothing, p.length_scale_m)
    w_sol, _ = solve3_rows(AtA[:, 0], AtA[:, 1], AtA[:, 2], -wf)
    lam_p = np.einsum("bki,bi->bk", A, np.where(ok[:, None], w_sol, 0.0))  # minimum-norm forces
    # Null vector of G = Aᵀ (3×4): signed 3×3 minors.
    # Null vector of G = Aᵀ (3×4): η_c = (−1)^c det(A without row c), each a triple product of three rows.
    r0, r1, r2, r3 = A[:, 0], A[:, 1], A[:, 2], A[:, 3]
    eta = np.stack(
        (dot(r1, cross3(r2, r3)), -dot(r0, cross3(r2, r3)), dot(r0, cross3(r1, r3)), -dot(r0, cross3(r1, r2))),
        axis=-1,
    )
    eta = eta / np.maximum(_norm(eta), 1e-300)[:, None]
    mu = p.mu_c
    # Constraints a + τ c ≥ 0: λ_n ≥ 0 and μ λ_n ∓ λ_t ≥ 0 for both contacts.
    cons_a, cons_c = [], []
    for ln, lt in ((0, 1), (2, 3)):
        cons_a += [lam_p[:, ln], mu * lam_p[:, ln] - lam_p[:, lt], mu * lam_p[:, ln] + lam_p[:, lt]]
        cons_c += [eta[:, ln], mu * eta[:, ln] - eta[:, lt], mu * eta[:, ln] + eta[:, lt]]
    ca, cc = np.stack(cons_a, axis=-1), np.stack(cons_c, axis=-1)
    tf = s.tol_force_N
    flat = np.abs(cc) <= 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -ca / cc
    tau_lo = np.max(np.where(~flat & (cc > 0), bound, -np.inf), axis=-1)
    tau_hi = np.min(np.where(~flat & (cc < 0), bound, np.inf), axis=-1)
    ok &= np.all(~flat | (ca >= -tf), axis=-1)
    ok &= tau_lo <= tau_hi + tf
    tau_lo = np.where(ok, tau_lo, 0.0)
    tau_hi = np.where(ok, np.maximum(tau_hi, tau_lo), 0.0)
    tau = np.clip(0.0, tau_lo, tau_hi)
    lam = lam_p + tau[:, None] * eta
    ln = lam[:, [0, 2]]
    lt = lam[:, [1, 3]]
    with np.errstate(invalid="ignore"):
        ends = [lam_p + t[:, None] * eta for t in (tau_lo, tau_hi)]
    ln_ends = np.stack([e[:, [0, 2]] for e in ends], axis=0)
    lt_ends = np.stack([e[:, [1, 3]] for e in ends], axis=0)
    unbounded = np.isinf(tau_lo) | np.isinf(tau_hi)
    ln_ends = np.where(np.isfinite(ln_ends), ln_ends, ln[None])
    lt_ends = np.where(np.isfinite(lt_ends), lt_ends, lt[None])
    force_max = np.max(np.hypot(ln_ends, lt_ends), axis=0)
    moves = np.abs(eta[:, [0, 2]]) + np.abs(eta[:, [1, 3]]) > 1e-12
    force_max = np.where(unbounded[:, None] & moves, np.inf, force_max)
    ln_min = np.where(unbounded[:, None] & (eta[:, [0, 2]] < 0), -np.inf, np.min(ln_ends, axis=0))
    ln_max = np.where(unbounded[:, None] & (eta[:, [0, 2]] > 0), np.inf, np.max(ln_ends, axis=0))
    ok &= p.active[:, 0] & p.active[:, 1]
    return _Group(
        ok[:, None],
        xi[:, None],
        ln[:, None],
        lt[:, None],
        ln_min[:, None],
        ln_max[:, None],
        force_max[:, None],
        [(STICK, STICK)],
    )


# ---------------------------------------------------------------------------------------------------------


def _merge(groups: list[_Group], length: F64, truncated: B8, plane_twists: F64, s: SolverSettings) -> ContactSolutions:
    cat = {
        name: np.concatenate([getattr(g, name) for g in groups], axis=1)
        for name in ("valid", "twist", "lambda_n", "lambda_t", "lambda_n_min", "lambda_n_max", "force_max")
    }
    modes = np.array([m for g in groups for m in g.modes], dtype=np.int8)
    valid = cat["valid"]
    for name in ("twist", "lambda_n", "lambda_t", "lambda_n_min", "lambda_n_max", "force_max"):
        cat[name] = np.where(valid[..., None], cat[name], 0.0)
    # Few slots are valid per problem: compare only those (gathered to the front, in slot order).
    order = np.argsort(~valid, axis=1, kind="stable")[:, : max(int(np.max(np.sum(valid, axis=1), initial=0)), 1)]
    tw = np.take_along_axis(cat["twist"], order[..., None], axis=1)
    tw = tw * np.stack((np.ones_like(length), np.ones_like(length), length), axis=-1)[:, None, :]
    ok = np.take_along_axis(valid, order, axis=1)
    diff = np.sum(np.abs(tw[:, :, None, :] - tw[:, None, :, :]), axis=-1)
    mag = np.sum(np.abs(tw), axis=-1)
    close = diff <= s.merge_tol_m_s + 1e-6 * np.maximum(mag[:, :, None], mag[:, None, :])
    earlier = np.tril(np.ones((order.shape[1], order.shape[1]), dtype=bool), k=-1)
    dup_compact = np.any(close & earlier[None] & ok[:, None, :], axis=-1) & ok
    dup = np.zeros_like(valid)
    np.put_along_axis(dup, order, dup_compact, axis=1)
    return ContactSolutions(
        valid=valid,
        distinct=valid & ~dup,
        twist=cat["twist"],
        lambda_n=cat["lambda_n"],
        lambda_t=cat["lambda_t"],
        lambda_n_min=cat["lambda_n_min"],
        lambda_n_max=cat["lambda_n_max"],
        force_max=cat["force_max"],
        modes=modes,
        truncated=truncated,
        plane_twists=plane_twists,
    )


def _solve_chunk(
    p: ContactProblem, s: SolverSettings, warm_start: F64 | None, groups: frozenset[ModeGroup]
) -> ContactSolutions:
    truncated = np.zeros(p.batch, dtype=bool)
    unconverged = np.zeros(p.batch, dtype=bool)
    plane_twists = np.full((p.batch, len(K1_PAIRS), 3), np.nan) if warm_start is None else warm_start
    # Slot order puts the most determinate description of a motion first, so merging keeps it.
    found = []
    if ModeGroup.STICK_STICK in groups:
        found.append(_solve_k4(p, s))
    if ModeGroup.STICK_SLIDE in groups:
        found.append(_solve_k3(p, s))
    if ModeGroup.TWO_ROWS in groups:
        k2, truncated = _solve_k2(p, s)
        found.append(k2)
    if ModeGroup.ONE_SLIDE in groups:
        k1, plane_twists, unconverged = _solve_k1(p, s, warm_start)
        found.append(k1)
    if ModeGroup.FREE in groups:
        found.append(_solve_k0(p, s))
    return _merge(found, p.length_scale_m, truncated | unconverged, plane_twists, s)


def solve_contacts_reference(
    problem: ContactProblem,
    settings: SolverSettings = DEFAULT_SETTINGS,
    warm_start: F64 | None = None,
    groups: frozenset[ModeGroup] = ALL_GROUPS,
) -> ContactSolutions:
    """All solutions of every problem in the batch (or, with `groups`, those of some mode pairs only).

    Args:
        problem: the batch of problems.
        settings: numerical settings.
        warm_start: `plane_twists` of a previous solve of nearby problems, `(B, 4, 3)`, or None.
        groups: the mode groups to solve; all of them (every solution) by default.

    Returns:
        Candidate slots for every problem; `distinct` marks the solutions.
    """
    B = problem.batch
    if settings.chunk >= B:
        return _solve_chunk(problem, settings, warm_start, groups)
    parts = [
        _solve_chunk(
            problem.take(slice(i, i + settings.chunk)),
            settings,
            None if warm_start is None else warm_start[i : i + settings.chunk],
            groups,
        )
        for i in range(0, B, settings.chunk)
    ]
    fields = {name: np.concatenate([getattr(part, name) for part in parts], axis=0) for name in parts[0].__dict__}
    fields["modes"] = parts[0].modes
    return ContactSolutions(**fields)
