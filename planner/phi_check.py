"""Φ at one step of a batched rollout (paper Eqs. 8–10, docs/physics.md §3.1), compiled.

`phi_violations` runs at every step over every solution slot of every sample (`(B, C)` slots, C ≈ 46), where
numpy's masked reductions cost milliseconds a step; the compiled loop visits each slot once. The numpy form it
reproduces exactly (cause and force, NaN included) is kept as `phi_violations_reference` for the tests.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64
from sim_backend.mechanics.compiled_kernel import kernel
from sim_backend.mechanics.contact_problem import ContactGeometry
from sim_backend.mechanics.contact_types import ContactSolutions


@kernel
def _phi(
    valid: Any,
    ln_min: F64,
    force_max: F64,
    twist: F64,
    edge: Any,
    arc: F64,
    edges: Any,
    lengths: F64,
    lambda_min: float,
    lambda_scale: float,
    t_max: float,
    force_scale: float,
    speed2_max: float,
    spin_limit: float,
    rog: float,
    clear: float,
    cause: Any,
    force: F64,
) -> None:
    B, C = valid.shape
    for b in range(B):
        any_valid = False
        too_fast = False
        low0 = low1 = np.inf
        f = -np.inf
        for s in range(C):
            ok = valid[b, s]
            for q in range(2):
                v = force_max[b, s, q] if ok else 0.0
                # np.min/np.max propagate a NaN.
                if math.isnan(f) or math.isnan(v):
                    f = np.nan
                elif v > f:
                    f = v
                if ok:
                    m = ln_min[b, s, q]
                    low = low0 if q == 0 else low1
                    if not math.isnan(low) and (math.isnan(m) or m < low):
                        if q == 0:
                            low0 = m
                        else:
                            low1 = m
            if ok:
                any_valid = True
                v2 = twist[b, s, 0] ** 2 + twist[b, s, 1] ** 2
                spin = rog * twist[b, s, 2] ** 2
                too_fast = too_fast or v2 > speed2_max or spin > spin_limit
        off_edge = False
        for q in range(2):
            off_edge = off_edge or edge[b, q] != edges[q] or arc[b, q] < clear or arc[b, q] > lengths[q] - clear
        fs = f * force_scale
        force[b] = fs
        weak = any_valid and (low0 * lambda_scale < lambda_min or low1 * lambda_scale < lambda_min)
        if not any_valid:
            cause[b] = 0
        elif off_edge:
            cause[b] = 1
        elif weak:
            cause[b] = 2
        elif fs > t_max:
            cause[b] = 3
        elif too_fast:
            cause[b] = 4
        else:
            cause[b] = -1


def phi_violations(
    sol: ContactSolutions, geo: ContactGeometry, edges: NDArray[np.int64], edge_lengths: F64, limits: Any
) -> tuple[NDArray[np.int64], F64]:
    """Per sample: the first cause index into `rollout.CAUSES` (−1: none) and the worst-case contact force.

    Args:
        sol: every solution at this step.
        geo: the contact geometry at this step.
        edges: `(2,)` each robot's nominal edge.
        edge_lengths: `(2,)` those edges' lengths [m].
        limits: `rollout.PhiLimits`.
    """
    B = sol.valid.shape[0]
    cause = np.empty(B, dtype=np.int64)
    force = np.empty(B)
    c = np.ascontiguousarray
    _phi(
        c(sol.valid),
        c(sol.lambda_n_min),
        c(sol.force_max),
        c(sol.twist),
        c(geo.edge, dtype=np.int64),
        c(geo.arc, dtype=np.float64),
        c(edges, dtype=np.int64),
        c(edge_lengths, dtype=np.float64),
        float(limits.lambda_min_N),
        float(limits.lambda_scale),
        float(limits.t_max_N),
        float(limits.force_scale),
        float(limits.speed2_max),
        float(limits.spin_limit),
        float(limits.radius_of_gyration_m),
        float(limits.vertex_clearance_m),
        cause,
        force,
    )
    return cause, force


def phi_violations_reference(
    sol: ContactSolutions, geo: ContactGeometry, edges: NDArray[np.int64], edge_lengths: F64, limits: Any
) -> tuple[NDArray[np.int64], F64]:
    """`phi_violations` in numpy (the product's form before it was compiled; tests compare the two)."""
    valid = sol.valid
    any_valid = np.any(valid, axis=1)
    ln_min = np.min(np.where(valid[..., None], sol.lambda_n_min, np.inf), axis=1) * limits.lambda_scale
    force = np.max(np.where(valid[..., None], sol.force_max, 0.0), axis=(1, 2)) * limits.force_scale
    v2 = sol.twist[..., 0] ** 2 + sol.twist[..., 1] ** 2
    spin = limits.radius_of_gyration_m * sol.twist[..., 2] ** 2
    too_fast = np.any(valid & ((v2 > limits.speed2_max) | (spin > limits.spin_limit)), axis=1)
    clear = limits.vertex_clearance_m
    off_edge = (geo.edge != edges[None, :]) | (geo.arc < clear) | (geo.arc > edge_lengths[None, :] - clear)
    flags = np.stack(
        (
            ~any_valid,
            np.any(off_edge, axis=1),
            any_valid & np.any(ln_min < limits.lambda_min_N, axis=1),
            force > limits.t_max_N,
            too_fast,
        ),
        axis=1,
    )
    cause = np.where(np.any(flags, axis=1), np.argmax(flags, axis=1), -1)
    return cause.astype(np.int64), force
