"""Quasi-static time stepping of the part pushed by two kinematic robots (docs/physics.md §2.4).

One step, in this order (a fixed order, so replays are bit-exact):
1. contact geometry of both robot disks against the part at its current pose;
2. every solution of the contact problem (gap/h stabilised);
3. one solution is propagated: the one closest to the previous step's twist (continuity), or on the first
   step the one of least frictional dissipation; ties go to the lower slot;
4. the part moves exactly for a constant twist over dt (a rotation about the instantaneous centre);
5. the robots move by their velocities times dt (they are kinematic: the part does not push them).

All functions are pure and batched over a leading sample axis B.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64, rot2
from sim_backend.mechanics.compiled_solver import (
    ALL_BITS,
    DIRS,
    LADDER,
    PLANE_SLOTS,
    closest_solution,
    group_bits,
    solutions_of,
    solve_contacts,
)
from sim_backend.mechanics.compiled_step import (
    ENUMERATED,
    P_DT,
    P_EPS,
    P_GAP,
    P_LENGTH,
    P_MERGE,
    P_RADIUS,
    P_RTOL,
    P_TF,
    P_TV,
    step_world,
    world_geometry,
)
from sim_backend.mechanics.contact_problem import (
    ContactGeometry,
    build_problem,
    build_problem_reference,
    contact_geometry,
    contact_geometry_reference,
)
from sim_backend.mechanics.contact_solver_reference import solve_contacts_reference
from sim_backend.mechanics.contact_types import (
    ALL_GROUPS,
    DEFAULT_SETTINGS,
    ContactMode,
    ContactProblem,
    ContactSolutions,
    ModeGroup,
    SolverSettings,
    mode_group,
    scan_tangents,
    slot_modes,
)
from sim_backend.mechanics.support_friction import dissipation

SolveFn = Callable[[ContactProblem, SolverSettings, F64 | None, frozenset[ModeGroup]], ContactSolutions]
"""A contact solver: (problem, settings, warm start, groups) → solutions."""


@dataclass(frozen=True)
class Mechanics:
    """One implementation of the mechanics: the contact solver, the contact geometry and the problem assembly.

    `COMPILED` is the product (numba kernels); `REFERENCE` their numpy references, which give the same bits
    (tested) many times slower. A run picks one by argument (`StepSettings.implementation`, from the scenario's
    `[mechanics] implementation`), never by patching a module.
    """

    name: str
    solve: SolveFn
    geometry: Callable[[F64, F64, F64, float], ContactGeometry]
    problem: Callable[..., ContactProblem]


COMPILED = Mechanics("compiled", solve_contacts, contact_geometry, build_problem)
REFERENCE = Mechanics("reference", solve_contacts_reference, contact_geometry_reference, build_problem_reference)
IMPLEMENTATIONS = {m.name: m for m in (COMPILED, REFERENCE)}
"""The implementations by the names a scenario's `[mechanics] implementation` takes."""


@dataclass(frozen=True)
class PartBatch:
    """Per-sample physical parameters of the pushed part.

    Attributes:
        vertices_body: `(n, 2)` part polygon [m; body frame, COM at the origin], clockwise.
        supports_body: `(B, 3, 2)` support points [m; body frame].
        support_friction_N: `(B, 3)` μ_s w_i [N].
        mu_c: `(B,)` robot–part friction coefficients.
    """

    vertices_body: F64
    supports_body: F64
    support_friction_N: F64
    mu_c: F64

    @property
    def batch(self) -> int:
        """Number of samples B."""
        return int(self.mu_c.shape[0])

    def take(self, index: NDArray[np.intp]) -> PartBatch:
        """The samples at `index`."""
        return PartBatch(
            vertices_body=self.vertices_body,
            supports_body=self.supports_body[index],
            support_friction_N=self.support_friction_N[index],
            mu_c=self.mu_c[index],
        )


@dataclass(frozen=True)
class StepSettings:
    """Settings shared by every step.

    Attributes:
        dt_s: time step [s].
        robot_radius_m: robot disk radius [m].
        contact_gap_m: activation distance of a contact [m].
        smoothing: dimensionless ε of the regularised support friction.
        length_scale_m: L of the regulariser (the part's circumradius about the COM) [m].
        solver: contact solver settings.
        implementation: which implementation of the mechanics runs (the product's, unless a bench or a debugging
            session asks for the references).
    """

    dt_s: float
    robot_radius_m: float
    contact_gap_m: float
    smoothing: float
    length_scale_m: float
    solver: SolverSettings = DEFAULT_SETTINGS
    implementation: Mechanics = COMPILED


@dataclass(frozen=True)
class ContactState:
    """Geometry and every solution at one instant.

    Attributes:
        geometry: contact geometry.
        solutions: all contact solutions.
        chosen: `(B,)` slot of the propagated solution, −1 where there is none.
        twist: `(B, 3)` propagated twist (zero where there is none).
        complete: `solutions` holds every solution (False: only those of the persisted mode pair).
        at_rest: no contact was active: the part rests (zero twist, zero forces), `solutions` is the shared
            read-only at-rest solution.
    """

    geometry: ContactGeometry
    solutions: ContactSolutions
    chosen: NDArray[np.int64]
    twist: F64
    complete: bool = True
    at_rest: bool = False

    @property
    def modes(self) -> tuple[ContactMode, ContactMode] | None:
        """Mode pair of the propagated solution of sample 0 (None without one)."""
        c = int(self.chosen[0])
        if c < 0:
            return None
        m = self.solutions.modes[c]
        return ContactMode(int(m[0])), ContactMode(int(m[1]))


def solve_state(
    pose: F64,
    robot_centres: F64,
    robot_velocities: F64,
    part: PartBatch,
    settings: StepSettings,
    previous_twist: F64 | None = None,
    warm_start: F64 | None = None,
    solve: SolveFn | None = None,
) -> ContactState:
    """All contact solutions at the current state, and the one to propagate.

    Args:
        pose: `(B, 3)` part poses.
        robot_centres: `(B, 2, 2)` robot centres [m; world].
        robot_velocities: `(B, 2, 2)` robot velocities [m/s; world].
        part: per-sample part parameters.
        settings: step settings.
        previous_twist: `(B, 3)` twist propagated at the previous step, or None on the first step.
        warm_start: `plane_twists` of the previous step's solutions, or None.
        solve: the contact solver; the implementation's (`settings.implementation`) when None.
    """
    solve = solve or settings.implementation.solve
    geometry, problem = _problem(pose, robot_centres, robot_velocities, part, settings)
    solutions = solve(problem, settings.solver, warm_start, ALL_GROUPS)
    chosen, twist = select_solution(
        solutions,
        previous_twist,
        problem.support_offsets,
        problem.support_friction,
        settings.smoothing,
        settings.length_scale_m,
    )
    return ContactState(geometry=geometry, solutions=solutions, chosen=chosen, twist=twist)


def _problem(
    pose: F64,
    robot_centres: F64,
    robot_velocities: F64,
    part: PartBatch,
    settings: StepSettings,
    robot_spins: F64 | None = None,
) -> tuple[ContactGeometry, ContactProblem]:
    geometry = settings.implementation.geometry(pose, part.vertices_body, robot_centres, settings.robot_radius_m)
    return geometry, _assemble(pose, geometry, robot_velocities, part, settings, robot_spins)


def _assemble(
    pose: F64,
    geometry: ContactGeometry,
    robot_velocities: F64,
    part: PartBatch,
    settings: StepSettings,
    robot_spins: F64 | None,
) -> ContactProblem:
    return settings.implementation.problem(
        pose,
        geometry,
        robot_velocities,
        part.supports_body,
        part.support_friction_N,
        part.mu_c,
        contact_gap_m=settings.contact_gap_m,
        smoothing=settings.smoothing,
        length_scale_m=settings.length_scale_m,
        dt_s=settings.dt_s,
        robot_spins=robot_spins,
        robot_radius_m=settings.robot_radius_m,
    )


# The closed-form groups switch among each other as a contact flips between sticking and sliding: persist them
# together, so such a flip does not cost a full enumeration.
_CLOSED_FORM = frozenset({ModeGroup.STICK_STICK, ModeGroup.STICK_SLIDE})
_PERSIST = {
    ModeGroup.STICK_STICK: _CLOSED_FORM,
    ModeGroup.STICK_SLIDE: _CLOSED_FORM,
    ModeGroup.TWO_ROWS: frozenset({ModeGroup.TWO_ROWS}),
    ModeGroup.ONE_SLIDE: frozenset({ModeGroup.ONE_SLIDE}),
    ModeGroup.FREE: frozenset({ModeGroup.FREE}),
}
# Then, cheapest first: the order in which a world looks for a solution when its previous group has none.
_CASCADE = (
    _CLOSED_FORM,
    frozenset({ModeGroup.TWO_ROWS}),
    frozenset({ModeGroup.ONE_SLIDE}),
    frozenset({ModeGroup.FREE}),
)


_AT_REST: dict[tuple[SolveFn, SolverSettings], tuple[ContactSolutions, NDArray[np.int64], F64]] = {}


def _at_rest(
    problem: Callable[[], ContactProblem], settings: SolverSettings, solve: SolveFn
) -> tuple[ContactSolutions, NDArray[np.int64], F64]:
    """The free group's solution of a problem with no active contact, its slot and the zero twist: the part at
    rest, whatever the rest of the problem says (both separations are admissible, every force is zero, no warm
    start to hand back).

    Most steps of a simulated world have the robots near but not touching the part; solved once per solver
    (`problem` builds the first such problem), shared read-only.
    """
    key = (solve, settings)
    rest = _AT_REST.get(key)
    if rest is None:
        sol = solve(problem(), settings, None, frozenset({ModeGroup.FREE}))
        free = np.full(1, sol.modes.shape[0] - 1, dtype=np.int64)  # the sep/sep slot is the last in any layout
        rest = (sol, free, np.zeros((1, 3)))
        for value in (*(getattr(sol, name) for name in sol.__dict__), free, rest[2]):
            if isinstance(value, np.ndarray):
                value.flags.writeable = False  # shared by every such step: nobody may change it
        _AT_REST[key] = rest
    return rest


def solve_state_persistent(
    pose: F64,
    robot_centres: F64,
    robot_velocities: F64,
    part: PartBatch,
    settings: StepSettings,
    previous: ContactState | None,
    robot_spins: F64 | None = None,
    solve: SolveFn | None = None,
) -> ContactState:
    """One simulated world (B = 1): keep the previous mode group while it still solves the problem.

    A simulated world needs one physically consistent motion per step, not every solution: the propagated
    solution comes from the previous step's group of mode pairs (the closed-form stick/stick and stick/slide
    pairs count as one group) while that group has a solution (the one closest to the previous twist), else
    from the first group with one in the order closed-form, two-row, single-slide, free. Only when no group
    has a solution does the full enumeration run, to report it. With no contact active the part is at rest.
    The robustness check, which needs every solution, uses `solve_state`.
    `robot_spins` `(1, 2)` [rad/s] adds each disk's surface speed ω r at its contact.
    """
    impl = settings.implementation
    solve = solve or impl.solve
    if previous is not None and impl is COMPILED and solve is COMPILED.solve and pose.shape[0] == 1:
        return _persistent_compiled(pose, robot_centres, robot_velocities, part, settings, previous, robot_spins)
    geometry = impl.geometry(pose, part.vertices_body, robot_centres, settings.robot_radius_m)
    gap = geometry.gap
    if not (gap[0, 0] < settings.contact_gap_m or gap[0, 1] < settings.contact_gap_m):
        # No contact is active (build_problem's `active`, from the geometry alone): the part rests, and the
        # problem need not be assembled unless the at-rest solution is not cached yet.
        sol, free, still = _at_rest(
            lambda: _assemble(pose, geometry, robot_velocities, part, settings, robot_spins), settings.solver, solve
        )
        return ContactState(geometry, sol, free, still, complete=False, at_rest=True)
    problem = _assemble(pose, geometry, robot_velocities, part, settings, robot_spins)
    prev_twist = None if previous is None else previous.twist
    warm = None if previous is None else previous.solutions.plane_twists
    modes = None if previous is None else previous.modes
    first = _PERSIST[mode_group(modes)] if modes is not None else None
    order = ([first] if first is not None else []) + [g for g in _CASCADE if g != first]
    for groups in order:
        sol = solve(problem, settings.solver, warm, groups)
        if np.any(sol.distinct):
            chosen, twist = select_solution(
                sol,
                prev_twist,
                problem.support_offsets,
                problem.support_friction,
                settings.smoothing,
                settings.length_scale_m,
            )
            return ContactState(geometry, sol, chosen, twist, complete=False)
        if ModeGroup.ONE_SLIDE in groups:
            warm = sol.plane_twists
    # No group has a solution: confirm with the full enumeration (and report it as such).
    sol = solve(problem, settings.solver, warm, ALL_GROUPS)
    chosen, twist = select_solution(
        sol,
        prev_twist,
        problem.support_offsets,
        problem.support_friction,
        settings.smoothing,
        settings.length_scale_m,
    )
    return ContactState(geometry, sol, chosen, twist, complete=True)


# Per group of the previous solution (None: no solution), the group bit masks in the order they are tried.
_ORDER: dict[ModeGroup | None, NDArray[np.int64]] = {}


def _order(group: ModeGroup | None) -> NDArray[np.int64]:
    order = _ORDER.get(group)
    if order is None:
        first = _PERSIST[group] if group is not None else None
        groups = ([first] if first is not None else []) + [g for g in _CASCADE if g != first]
        order = np.array([group_bits(g) for g in groups], dtype=np.int64)
        _ORDER[group] = order
    return order


def _persistent_compiled(
    pose: F64,
    robot_centres: F64,
    robot_velocities: F64,
    part: PartBatch,
    settings: StepSettings,
    previous: ContactState,
    robot_spins: F64 | None,
) -> ContactState:
    """`solve_state_persistent` of one world with a previous state in two compiled calls (`compiled_step`)."""
    verts = part.vertices_body if part.vertices_body.ndim == 3 else part.vertices_body[None]
    gap, point, normal, edge, arc, inside = world_geometry(verts, pose, robot_centres, settings.robot_radius_m)
    geometry = ContactGeometry(gap=gap, point=point, normal=normal, edge=edge, arc=arc, centre_inside=inside)
    cg = settings.contact_gap_m
    if not (gap[0, 0] < cg or gap[0, 1] < cg):
        sol, free, still = _at_rest(
            lambda: _assemble(pose, geometry, robot_velocities, part, settings, robot_spins),
            settings.solver,
            solve_contacts,
        )
        return ContactState(geometry, sol, free, still, complete=False, at_rest=True)
    consts = _STEP_CONSTANTS.get(settings)
    if consts is None:
        consts = _STEP_CONSTANTS[settings] = _step_constants(settings)
    params, max_roots, tan_beta, modes = consts
    spins = np.zeros((1, robot_centres.shape[1])) if robot_spins is None else robot_spins
    # After a step at rest the previous state holds the shared, read-only at-rest arrays: numba types read-only
    # arrays apart, and a copy on that one step keeps one compiled signature.
    warm, prev_twist = previous.solutions.plane_twists, previous.twist
    if not warm.flags.writeable:
        warm = warm.copy()
    if not prev_twist.flags.writeable:
        prev_twist = prev_twist.copy()
    out = step_world(
        params,
        max_roots,
        ALL_BITS,
        modes.shape[0],
        PLANE_SLOTS,
        tan_beta,
        DIRS,
        LADDER,
        gap,
        point,
        normal,
        pose,
        robot_velocities,
        part.supports_body,
        spins,
        part.support_friction_N,
        part.mu_c,
        warm,
        prev_twist,
        _order(mode_group(previous.modes) if previous.modes is not None else None),
    )
    outputs, chosen, twist, outcome = out
    solutions = solutions_of(outputs, modes)
    return ContactState(geometry, solutions, chosen, twist, complete=outcome == ENUMERATED)


_STEP_CONSTANTS: dict[StepSettings, tuple[F64, int, F64, NDArray[np.int8]]] = {}


def _step_constants(settings: StepSettings) -> tuple[F64, int, F64, NDArray[np.int8]]:
    """`step_world`'s parameter array, root slots, scan grid and slot modes for `settings` (cached per settings)."""
    s = settings.solver
    values = {
        P_RADIUS: settings.robot_radius_m,
        P_DT: settings.dt_s,
        P_GAP: settings.contact_gap_m,
        P_LENGTH: settings.length_scale_m,
        P_EPS: float(settings.smoothing),
        P_TF: s.tol_force_N,
        P_TV: s.tol_velocity_m_s,
        P_RTOL: s.residual_tol_N,
        P_MERGE: s.merge_tol_m_s,
    }
    params = np.array([values[k] for k in range(len(values))], dtype=np.float64)
    params.flags.writeable = False
    return params, s.max_roots_per_mode, scan_tangents(s.scan_points_per_support), slot_modes(s.max_roots_per_mode)


def select_solution(
    solutions: ContactSolutions,
    previous_twist: F64 | None,
    support_offsets: F64,
    support_friction_N: F64,
    smoothing: float,
    length_scale_m: float,
) -> tuple[NDArray[np.int64], F64]:
    """The propagated solution: closest to the previous twist, else least dissipation; lowest slot on ties.

    Returns:
        (slot `(B,)` with −1 where no solution exists, twist `(B, 3)`).
    """
    if previous_twist is not None:
        return closest_solution(solutions, previous_twist, length_scale_m)
    cost = dissipation(
        solutions.twist,
        support_offsets[:, None],
        support_friction_N[:, None],
        smoothing,
        length_scale_m,
    )
    cost = np.where(solutions.distinct, cost, np.inf)
    slot = np.argmin(cost, axis=-1)
    has = np.any(solutions.distinct, axis=-1)
    twist = np.take_along_axis(solutions.twist, slot[:, None, None], axis=1)[:, 0, :]
    return np.where(has, slot, -1).astype(np.int64), np.where(has[:, None], twist, 0.0)


def advance_pose(pose: F64, twist: F64, dt_s: float) -> F64:
    """Pose after moving with a constant twist for dt (exact: a rotation about the instantaneous centre).

    The COM velocity rotates with the body, so c(dt) = c + ∫₀^dt R(ω s) v ds.
    """
    x = twist[:, 2] * dt_s
    a = dt_s * np.sinc(x / np.pi)  # sin(x)/ω
    b = dt_s * np.sin(0.5 * x) * np.sinc(x / (2.0 * np.pi))  # (1 − cos x)/ω
    vx, vy = twist[:, 0], twist[:, 1]
    out = pose.copy()
    out[:, 0] += a * vx - b * vy
    out[:, 1] += b * vx + a * vy
    out[:, 2] += x
    return out


def body_displacement(start: F64, end: F64) -> F64:
    """Pose `end` expressed in the frame of pose `start`: (dx, dy, dθ), `(B, 3)`."""
    R = rot2(-start[:, 2])
    d = np.einsum("bij,bj->bi", R, end[:, :2] - start[:, :2])
    return np.concatenate((d, (end[:, 2] - start[:, 2])[:, None]), axis=-1)
