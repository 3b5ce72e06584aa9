"""Three-point support model: support loads (paper Eq. 2) and the support friction wrench.

Model (docs/physics.md §2.1). The part rests on three support points with world-frame offsets a_i from the centre
of mass. For a part twist ξ = (v_x, v_y, ω) (COM velocity [m/s], spin [rad/s], world frame) support i slides
at u_i = v + ω J a_i = M_i ξ with J a = (−a_y, a_x) and M_i = [I₂ | J a_i]. Isotropic Coulomb friction gives
f_i = −μ_s w_i u_i/|u_i|, and the resultant wrench about the COM is

    w_f(ξ) = −∇D(ξ),    D(ξ) = Σ_i μ_s w_i |M_i ξ|   (the dissipated power [W]).

|u_i| is regularised to s_i = sqrt(|u_i|² + ε²|ξ̃|²), where |ξ̃|² = v_x² + v_y² + (L ω)² with a length scale
L of the part, and ε is dimensionless (1e-5 by default). Unlike an absolute ε [m/s], this keeps D exactly
1-homogeneous (D(tξ) = t D(ξ), t > 0), so every contact mode's solution scales exactly with the robot speed;
the extra force is O(ε) of μ_s m g, far below every tolerance. Wrenches are (f_x [N], f_y [N], moment [N·m]).

Arrays: `a` is `(..., 3, 2)`, `fw` = μ_s w_i is `(..., 3)` [N], twists are `(..., 3)`, `length` is `(...)`
[m]; leading axes broadcast.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from geometry.linalg import F64, solve3_rows

#: Below this |ξ̃| [m/s] the part is at rest and w_f is taken as 0 (D is not differentiable at ξ = 0).
REST_SPEED_M_S = 1e-30


class SupportError(ValueError):
    """Support points that cannot carry the part (collinear, or the COM outside their triangle)."""


def support_loads(supports: F64, weight_N: float) -> F64:
    """Normal loads w_i at three support points (paper Eq. 2): Σ w_i = m g, Σ w_i s_i = 0.

    Args:
        supports: `(..., 3, 2)` support points relative to the COM [m; body frame].
        weight_N: part weight m g [N].

    Returns:
        `(..., 3)` loads [N]; NaN where the three points are collinear.
    """
    ones = np.ones((*supports.shape[:-2], 3))
    rhs = np.zeros((*supports.shape[:-2], 3))
    rhs[..., 0] = weight_N
    # Rows of the Eq. 2 system: [1 1 1], [s1x s2x s3x], [s1y s2y s3y].
    w, det = solve3_rows(ones, supports[..., 0], supports[..., 1], rhs)
    scale = np.max(np.abs(supports), axis=(-1, -2)) ** 2
    return np.where((np.abs(det) > 1e-12 * scale)[..., None], w, np.nan)


def support_loads_checked(supports: F64, weight_N: float) -> F64:
    """`support_loads` for one support set, raising instead of returning NaN or negative loads.

    Raises:
        SupportError: collinear supports or a COM outside the support triangle.
    """
    w = support_loads(supports, weight_N)
    if not np.all(np.isfinite(w)):
        msg = f"support points {supports.tolist()} are collinear: Eq. 2 has no unique solution"
        raise SupportError(msg)
    if np.any(w < 0.0):
        msg = (
            f"the centre of mass lies outside the support triangle {supports.tolist()} "
            f"(loads {w.tolist()} N): the part would tip"
        )
        raise SupportError(msg)
    return w


def support_velocities(twist: F64, a: F64) -> F64:
    """u_i = v + ω J a_i, `(..., 3, 2)` [m/s]."""
    vx = twist[..., 0:1]
    vy = twist[..., 1:2]
    om = twist[..., 2:3]
    return np.stack((vx - om * a[..., 1], vy + om * a[..., 0]), axis=-1)


def scaled_speed2(twist: F64, length: F64 | float) -> F64:
    """|ξ̃|² = v_x² + v_y² + (L ω)² [m²/s²]."""
    return cast(F64, twist[..., 0] ** 2 + twist[..., 1] ** 2 + (np.asarray(length) * twist[..., 2]) ** 2)


def _speeds(u: F64, twist: F64, eps: float, length: F64 | float) -> F64:
    reg2 = eps * eps * scaled_speed2(twist, length) + REST_SPEED_M_S**2
    return np.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2 + reg2[..., None])


def friction_wrench(twist: F64, a: F64, fw: F64, eps: float, length: F64 | float) -> F64:
    """Support friction wrench w_f(ξ) = −∇D(ξ) about the COM, `(..., 3)` [N, N, N·m]."""
    u = support_velocities(twist, a)
    s = _speeds(u, twist, eps, length)
    f = -(fw / s)[..., None] * u  # Coulomb part, (..., 3, 2)
    # ∂s_i/∂ξ also holds the regulariser's ε² Λ ξ / s_i, Λ = diag(1, 1, L²).
    reg = -eps * eps * np.sum(fw / s, axis=-1)
    moment = a[..., 0] * f[..., 1] - a[..., 1] * f[..., 0]
    lam3 = np.asarray(length) ** 2
    return np.stack(
        (
            f[..., 0].sum(-1) + reg * twist[..., 0],
            f[..., 1].sum(-1) + reg * twist[..., 1],
            moment.sum(-1) + reg * lam3 * twist[..., 2],
        ),
        axis=-1,
    )


def dissipation(twist: F64, a: F64, fw: F64, eps: float, length: F64 | float) -> F64:
    """Regularised frictional power D(ξ) = Σ μ_s w_i s_i, `(...)` [W]."""
    u = support_velocities(twist, a)
    return cast(F64, np.sum(fw * _speeds(u, twist, eps, length), axis=-1))
