"""Closed-form 2-D and 3-D linear algebra on stacks of tiny matrices.

The contact solver works on thousands of 3×3 systems at once; `numpy.linalg.solve` raises on the first
singular one, so these helpers return a determinant beside the result and let the caller mask singular
systems instead.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Iterable
from typing import cast

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def sum_in_order(values: Iterable[float]) -> float:
    """The floats added one by one, left to right, in double precision: the same bits on every Python.

    The built-in `sum()` of floats is compensated (Neumaier) from Python 3.12 on and naive before, so a core
    that sums with it computes other bits on 3.12 than on 3.11, and a trial's decisions diverge from there.
    This is 3.11's `sum()`, on every interpreter the lock serves.
    """
    return float(functools.reduce(operator.add, values, 0.0))


def cross3(a: F64, b: F64) -> F64:
    """Cross product of stacks of 3-vectors (last axis)."""
    # Filled in place rather than np.stack'ed: the same values, and a third of the cost on a single world's
    # tiny arrays, where numpy's per-call overhead is the whole cost.
    x = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out = np.empty((*x.shape, 3), dtype=x.dtype)
    out[..., 0] = x
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def dot(a: F64, b: F64) -> F64:
    """Inner product over the last axis."""
    return cast(F64, np.einsum("...i,...i->...", a, b))


def cross2(a: F64, b: F64) -> F64:
    """Scalar cross product a_x b_y − a_y b_x of stacks of 2-vectors."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def solve3_rows(r0: F64, r1: F64, r2: F64, rhs: F64) -> tuple[F64, F64]:
    """Solve A x = rhs where A has rows r0, r1, r2 (each `(..., 3)`), by the adjugate.

    Returns:
        (x, det): x is NaN where det == 0; the caller decides what "singular" means relative to scale.
    """
    c0 = cross3(r1, r2)
    c1 = cross3(r2, r0)
    c2 = cross3(r0, r1)
    det = dot(r0, c0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = np.where(det != 0.0, 1.0 / np.where(det != 0.0, det, 1.0), np.nan)
    # A^{-1} = [c0 c1 c2] / det (columns), so x = (c0 rhs0 + c1 rhs1 + c2 rhs2) / det.
    x = (c0 * rhs[..., 0:1] + c1 * rhs[..., 1:2] + c2 * rhs[..., 2:3]) * inv_det[..., None]
    return x, det


def solve3_cols(g0: F64, g1: F64, g2: F64, rhs: F64) -> tuple[F64, F64]:
    """Solve G x = rhs where G has columns g0, g1, g2 (each `(..., 3)`), by Cramer's rule.

    Returns:
        (x, det) with x NaN where det == 0.
    """
    det = dot(g0, cross3(g1, g2))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = np.where(det != 0.0, 1.0 / np.where(det != 0.0, det, 1.0), np.nan)
    x0 = dot(rhs, cross3(g1, g2)) * inv_det
    x1 = dot(g0, cross3(rhs, g2)) * inv_det
    x2 = dot(g0, cross3(g1, rhs)) * inv_det
    return np.stack((x0, x1, x2), axis=-1), det


def rot2(theta: F64 | float) -> F64:
    """Rotation matrices R(θ) with shape `(..., 2, 2)`."""
    c = np.cos(theta)
    s = np.sin(theta)
    out = np.empty((*np.shape(c), 2, 2))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    return out
