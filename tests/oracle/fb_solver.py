"""Reference solver for the two-contact quasi-static problem: multistart Fischer–Burmeister least squares.

Slow and obvious on purpose: it shares no code with `sim_backend.mechanics.contact_solver_reference` (not even the
friction wrench), writes Eqs. 3–7 as one residual of 11 unknowns, and solves it from many random starts with
scipy's least squares. It is the oracle the enumerator is checked against (docs/architecture.md, "numerical kernels").
"""

from __future__ import annotations

import math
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
    vx, vy, om = (float(v) for v in xi)
    return np.array(_wrench(vx, vy, om, a.tolist(), fw.tolist(), eps, length), dtype=np.float64)


def _wrench(
    vx: float, vy: float, om: float, a: list[list[float]], fw: list[float], eps: float, length: float
) -> tuple[float, float, float]:
    # In Python floats: the least squares calls this ~10^6 times per test, numpy's per-call cost dominated.
    reg = eps * eps * (vx * vx + vy * vy + (length * om) ** 2)
    tx = ty = tm = inv = 0.0
    for (ax, ay), f in zip(a, fw, strict=True):
        ux = vx - om * ay
        uy = vy + om * ax
        speed = math.sqrt(ux * ux + uy * uy + reg + 1e-60)
        fx, fy = -f * ux / speed, -f * uy / speed
        tx, ty, tm = tx + fx, ty + fy, tm + ax * fy - ay * fx
        inv += f / speed
    e2 = eps * eps * inv
    return tx - e2 * vx, ty - e2 * vy, tm - e2 * length * length * om


def _fb(x: float, y: float) -> float:
    return x + y - math.sqrt(x * x + y * y)


@dataclass(frozen=True)
class _Plain:
    """An `OracleProblem` in Python floats, for `residual`."""

    N: list[list[float]]
    T: list[list[float]]
    bn: list[float]
    bt: list[float]
    active: list[bool]
    a: list[list[float]]
    fw: list[float]
    mu_c: float
    eps: float
    length: float

    @classmethod
    def of(cls, p: OracleProblem) -> _Plain:
        return cls(
            p.N.tolist(), p.T.tolist(), p.bn.tolist(), p.bt.tolist(), [bool(x) for x in p.active], p.a.tolist(),
            p.fw.tolist(), p.mu_c, p.eps, p.length,
        )  # fmt: skip


def residual(z: F64, p: OracleProblem | _Plain, v_scale: float, f_scale: float) -> F64:
    """Scaled residual of Eqs. 3–7 at z = (ξ, λ_n, λ_t, σ⁺, σ⁻)."""
    q = p if isinstance(p, _Plain) else _Plain.of(p)
    zz = z.tolist()
    xi = [v * v_scale for v in zz[0:3]]
    ln = [v * f_scale for v in zz[3:5]]
    lt = [v * f_scale for v in zz[5:7]]
    sp = [v * v_scale for v in zz[7:9]]
    sm = [v * v_scale for v in zz[9:11]]
    w = _wrench(xi[0], xi[1], xi[2], q.a, q.fw, q.eps, q.length)
    out = [
        (q.N[0][i] * ln[0] + q.N[1][i] * ln[1] + q.T[0][i] * lt[0] + q.T[1][i] * lt[1] + w[i]) / f_scale
        for i in range(3)
    ]
    for j in range(2):
        if q.active[j]:
            vn = q.N[j][0] * xi[0] + q.N[j][1] * xi[1] + q.N[j][2] * xi[2] - q.bn[j]
            vt = q.T[j][0] * xi[0] + q.T[j][1] * xi[1] + q.T[j][2] * xi[2] - q.bt[j]
            out.append((vt - (sp[j] - sm[j])) / v_scale)
            out.append(_fb(vn / v_scale, ln[j] / f_scale))
            out.append(_fb(sp[j] / v_scale, (q.mu_c * ln[j] + lt[j]) / f_scale))
            out.append(_fb(sm[j] / v_scale, (q.mu_c * ln[j] - lt[j]) / f_scale))
        else:
            out += [ln[j] / f_scale, lt[j] / f_scale, sp[j] / v_scale, sm[j] / v_scale]
    return np.array(out)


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
    plain = _Plain.of(p)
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
            args=(plain, v_scale, f_scale),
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
