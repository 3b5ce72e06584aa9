"""One simulated world's contact step in a single compiled call: geometry, problem, group cascade, continuity.

`stepper.solve_state_persistent` on one world (B = 1) composed five compiled kernels (`geometry_batch`,
`problem_batch`, the solver once per mode group tried, `_closest`) with Python between them: building the
problem and solution objects, checking each group's solutions, and numba's argument dispatch for each call
(the solver alone takes 35 arguments). On a world's single problem that glue cost three times the arithmetic.
`world_geometry` and `step_world` run the same kernels in the same order on the same values, so every output
agrees to the last bit with the composed path (tests/unit/test_compiled_step.py compares bytes); only the Python
between them is gone. The geometry is a call of its own: most steps of a world have no contact active, and they
need nothing else.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from geometry.linalg import F64
from sim_backend.mechanics.compiled_kernel import kernel
from sim_backend.mechanics.compiled_problem import geometry_batch, problem_batch
from sim_backend.mechanics.compiled_solver import (
    G_K1,
    Batch,
    Grids,
    Out,
    Tolerances,
    closest_kernel,
    solve_range_kernel,
)

SOLVED, ENUMERATED = 1, 2
"""`step_world`'s outcomes: a group of the cascade had a solution; none had one and the full enumeration ran
(its solutions, possibly none, are the result)."""

P_RADIUS, P_DT, P_GAP, P_LENGTH, P_EPS, P_TF, P_TV, P_RTOL, P_MERGE = range(9)
"""Slots of `step_world`'s `params`: robot radius, dt, contact gap, length scale, smoothing ε and the solver's
tolerances (force, velocity, residual, merge). One array rather than nine arguments: numba's dispatch costs
per argument, and a world steps 25 times a second of simulated time."""


@kernel
def world_geometry(vertices_body: F64, pose: F64, centres: F64, radius: float) -> tuple[F64, F64, F64, Any, F64, Any]:
    """`contact_geometry` of one world: (gap, point, normal, edge, arc, centre_inside), allocated here."""
    m = centres.shape[1]
    gap = np.empty((1, m))
    point = np.empty((1, m, 2))
    normal = np.empty((1, m, 2))
    edge = np.empty((1, m), dtype=np.int64)
    arc = np.empty((1, m))
    inside = np.empty((1, m), dtype=np.bool_)
    geometry_batch(vertices_body, pose, centres, radius, gap, point, normal, edge, arc, inside)
    return gap, point, normal, edge, arc, inside


@kernel
def step_world(
    params: F64,
    max_roots: int,
    all_bits: int,
    slots: int,
    plane_slots: int,
    tan_beta: F64,
    dirs: F64,
    ladder: F64,
    gap: F64,
    point: F64,
    normal: F64,
    pose: F64,
    velocities: F64,
    supports_body: F64,
    spins: F64,
    support_friction: F64,
    mu: F64,
    warm_in: F64,
    previous_twist: F64,
    order: Any,
) -> tuple[Out, Any, F64, int]:
    """The persistent step of one world with an active contact and a previous state.

    `order` holds the group bit masks to try in turn (the previous group first, then the cascade); `all_bits`
    the full enumeration's. Returns the solution arrays of the last group tried (`Out`), as `solve_contacts`
    would return them for that group, the slot and twist of the solution closest to `previous_twist`, and the
    outcome.
    """
    m = normal.shape[1]
    radius, dt_s, contact_gap_m = params[P_RADIUS], params[P_DT], params[P_GAP]
    length_scale_m, eps = params[P_LENGTH], params[P_EPS]
    N = np.empty((1, m, 3))
    T = np.empty((1, m, 3))
    bn = np.empty((1, m))
    bt = np.empty((1, m))
    active = np.empty((1, m), dtype=np.bool_)
    offsets = np.empty(supports_body.shape)
    length = np.empty(1)
    problem_batch(
        pose,
        point,
        normal,
        gap,
        velocities,
        supports_body,
        spins,
        True,
        radius,
        dt_s,
        True,
        contact_gap_m,
        length_scale_m,
        N,
        T,
        bn,
        bt,
        active,
        offsets,
        length,
    )
    p = Batch(N, T, bn, bt, active, offsets, support_friction, mu, length)
    g = Grids(tan_beta, dirs, ladder)
    tol = Tolerances(eps, max_roots, params[P_TF], params[P_TV], params[P_RTOL], params[P_MERGE])
    C = slots
    valid = np.zeros((1, C), dtype=np.bool_)
    distinct = np.zeros((1, C), dtype=np.bool_)
    twist = np.zeros((1, C, 3))
    lam_n = np.zeros((1, C, 2))
    lam_t = np.zeros((1, C, 2))
    ln_min = np.zeros((1, C, 2))
    ln_max = np.zeros((1, C, 2))
    force_max = np.zeros((1, C, 2))
    plane = np.full((1, plane_slots, 3), np.nan)
    truncated = np.zeros(1, dtype=np.bool_)
    out = Out(valid, distinct, twist, lam_n, lam_t, ln_min, ln_max, force_max, plane, truncated)
    chosen = np.empty(1, dtype=np.int64)
    chosen_twist = np.empty((1, 3))
    warm = np.empty((1, plane_slots, 3))
    warm[:] = warm_in
    has_warm = True
    passes = order.shape[0]
    for i in range(passes + 1):
        bits = order[i] if i < passes else all_bits
        if i > 0:
            # Fresh outputs for every group tried, as each call of `solve_contacts` allocates them.
            valid[:] = False
            distinct[:] = False
            twist[:] = 0.0
            lam_n[:] = 0.0
            lam_t[:] = 0.0
            ln_min[:] = 0.0
            ln_max[:] = 0.0
            force_max[:] = 0.0
            plane[:] = np.nan
            truncated[:] = False
        solve_range_kernel(0, 1, p, g, tol, warm, has_warm, out, bits)
        found = False
        for s in range(C):
            if distinct[0, s]:
                found = True
                break
        if found or i == passes:
            closest_kernel(twist, distinct, previous_twist, length_scale_m, chosen, chosen_twist)
            outcome = SOLVED if i < passes else ENUMERATED
            return out, chosen, chosen_twist, outcome
        if bits & G_K1:
            # The plane minimisers of the single-slide group warm-start the groups after it.
            warm[:] = plane
    raise AssertionError("unreachable: the full enumeration's pass always returns")
