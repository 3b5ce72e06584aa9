"""Reference solver for the two-contact quasi-static problem: multistart Fischer–Burmeister least squares.

Slow and obvious on purpose: it shares no code with `sim_backend.mechanics.contact_solver_reference` (not even the
friction wrench), writes Eqs. 3–7 as one residual of 11 unknowns, and solves it from many random starts with
scipy's least squares. It is the oracle the enumerator is checked against (docs/architecture.md, "numerical kernels").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class OracleProblem:
    """One problem in plain arrays (the same meaning as `ContactProblem` with B = 1)."""

    N: F64  # (2, 3)
    T: F64  # (2, 3)
    bn: F64  # (2,)
    bt: F64  # (2,)
    active: NDArray[np.bool_]  # (2,)
    a: F64  # (3, 2)
    fw: F64  # (3,)
    mu_c: float
    eps: float
    length: float

    @classmethod
    def from_arrays(cls, problem: Any, b: int) -> OracleProblem:
        """Problem `b` of a batched `ContactProblem` (only its input arrays are read)."""
        return cls(
            N=problem.normal_rows[b],
            T=problem.tangent_rows[b],
            bn=problem.normal_rhs[b],
            bt=problem.tangent_rhs[b],
            active=problem.active[b],
            a=problem.support_offsets[b],
            fw=problem.support_friction[b],
            mu_c=float(problem.mu_c[b]),
            eps=problem.smoothing,
            length=float(problem.length_scale_m[b]),
        )


def support_wrench(xi: F64, a: F64, fw: F64, eps: float, length: float) -> F64:
    """Friction wrench −∇D of the three supports, written out term by term.

    D = Σ fw_i sqrt(|u_i|² + ε² (v_x² + v_y² + L² ω²)), the regularised Coulomb dissipation.
    """
    total = np.zeros(3)
    reg = eps * eps * (xi[0] ** 2 + xi[1] ** 2 + (length * xi[2]) ** 2)
    for i in range(3):
        ux = xi[0] - xi[2] * a[i, 1]
        uy = xi[1] + xi[2] * a[i, 0]
        speed = np.sqrt(ux * ux + uy * uy + reg + 1e-60)
        fx, fy = -fw[i] * ux / speed, -fw[i] * uy / speed
        total += np.array([fx, fy, a[i, 0] * fy - a[i, 1] * fx])
        total -= fw[i] * eps * eps * np.array([xi[0], xi[1], length * length * xi[2]]) / speed
    return total


def _fb(x: F64 | float, y: F64 | float) -> F64:
    return np.asarray(x + y - np.sqrt(x * x + y * y), dtype=np.float64)


def residual(z: F64, p: OracleProblem, v_scale: float, f_scale: float) -> F64:
    """Scaled residual of Eqs. 3–7 at z = (ξ, λ_n, λ_t, σ⁺, σ⁻)."""
    xi = z[0:3] * v_scale
    ln = z[3:5] * f_scale
    lt = z[5:7] * f_scale
    sp = z[7:9] * v_scale
    sm = z[9:11] * v_scale
    eq = p.N.T @ ln + p.T.T @ lt + support_wrench(xi, p.a, p.fw, p.eps, p.length)
    out = [eq / f_scale]
    for j in range(2):
        if p.active[j]:
            vn = p.N[j] @ xi - p.bn[j]
            vt = p.T[j] @ xi - p.bt[j]
            out.append(np.array([(vt - (sp[j] - sm[j])) / v_scale]))
            out.append(np.array([_fb(vn / v_scale, ln[j] / f_scale)]))
            out.append(np.array([_fb(sp[j] / v_scale, (p.mu_c * ln[j] + lt[j]) / f_scale)]))
            out.append(np.array([_fb(sm[j] / v_scale, (p.mu_c * ln[j] - lt[j]) / f_scale)]))
        else:
            out.append(np.array([ln[j], lt[j], sp[j], sm[j]]) / np.array([f_scale, f_scale, v_scale, v_scale]))
    return np.concatenate(out)


@dataclass(frozen=True)
class OracleSolution:
    """A converged solution: twist, forces and the final residual norm."""

    twist: F64
    lambda_n: F64
    lambda_t: F64
    residual: float


def solve(p: OracleProblem, starts: int, seed: int, tol: float = 1e-10) -> list[OracleSolution]:
    """Every converged solution found from `starts` random starting points (duplicates not merged)."""
    rng = np.random.default_rng(seed)
    v_scale = max(float(np.max(np.abs(np.concatenate((p.bn, p.bt))))), 1e-3)
    f_scale = max(float(np.sum(p.fw)), 1e-3)
    length = float(np.max(np.hypot(p.a[:, 0], p.a[:, 1])))
    found = []
    for _ in range(starts):
        z0 = np.concatenate(
            (
                rng.uniform(-2.0, 2.0, 2),
                rng.uniform(-2.0, 2.0, 1) / length,
                rng.uniform(0.0, 4.0, 2),
                rng.uniform(-2.0, 2.0, 2),
                rng.uniform(0.0, 2.0, 2),
                rng.uniform(0.0, 2.0, 2),
            )
        )
        r = least_squares(
            residual,
            z0,
            args=(p, v_scale, f_scale),
            method="lm",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=600,
        )
        norm = float(np.linalg.norm(r.fun))
        if norm < tol:
            z = r.x
            found.append(
                OracleSolution(
                    twist=z[0:3] * v_scale,
                    lambda_n=z[3:5] * f_scale,
                    lambda_t=z[5:7] * f_scale,
                    residual=norm,
                )
            )
    return found
