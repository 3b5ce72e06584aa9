"""The contact solver's types and tables, shared by the product (compiled) solver and its numpy reference.

A problem (`ContactProblem`), the numerical settings (`SolverSettings`), the solutions of a batch
(`ContactSolutions`), the contact modes and how the 16 mode pairs are grouped (`ModeGroup`) and laid out in
slots (`slot_modes`, `SlotLayout`). The layout is derived here once, from the mode tables; the compiled kernels
(`compiled_solver`) and the reference (`contact_solver_reference`) both read it from here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64

B8 = NDArray[np.bool_]
I8 = NDArray[np.int8]


class ContactMode(IntEnum):
    """Mode of one robot–part contact."""

    SEP = 0
    STICK = 1
    SLP = 2  # sliding with v_t > 0, friction λ_t = −μ_c λ_n
    SLN = 3  # sliding with v_t < 0, friction λ_t = +μ_c λ_n

    @property
    def label(self) -> str:
        """Short lowercase name used in JSON output (`sep`, `stick`, `slp`, `sln`)."""
        return self.name.lower()


SEP, STICK, SLP, SLN = ContactMode.SEP, ContactMode.STICK, ContactMode.SLP, ContactMode.SLN

K3_PAIRS = ((STICK, SLP), (STICK, SLN), (SLP, STICK), (SLN, STICK))
K2_PAIRS = ((SLP, SLP), (SLP, SLN), (SLN, SLP), (SLN, SLN), (STICK, SEP), (SEP, STICK))
K1_PAIRS = ((SLP, SEP), (SLN, SEP), (SEP, SLP), (SEP, SLN))


@dataclass(frozen=True)
class ContactProblem:
    """A batch of instantaneous two-contact problems.

    Attributes:
        normal_rows: N_j, `(B, 2, 3)` [1, 1, m].
        tangent_rows: T_j, `(B, 2, 3)`.
        normal_rhs: b_n,j, `(B, 2)` [m/s]: N_j ξ = b_n,j when the contact is closed.
        tangent_rhs: b_t,j, `(B, 2)` [m/s]: v_t,j = T_j ξ − b_t,j.
        active: `(B, 2)`: contacts that may carry force (the others are forced to `sep`).
        support_offsets: a_i, `(B, 3, 2)` [m; world frame, from the COM].
        support_friction: μ_s w_i, `(B, 3)` [N].
        mu_c: robot–part friction coefficient, `(B,)`.
        length_scale_m: L of the friction regulariser |ξ̃|² = |v|² + (L ω)², `(B,)` [m].
        smoothing: dimensionless ε of the regularised support friction (see `support_friction`).
    """

    normal_rows: F64
    tangent_rows: F64
    normal_rhs: F64
    tangent_rhs: F64
    active: B8
    support_offsets: F64
    support_friction: F64
    mu_c: F64
    length_scale_m: F64
    smoothing: float

    @property
    def batch(self) -> int:
        """Number of problems B."""
        return int(self.normal_rows.shape[0])

    def take(self, index: NDArray[np.intp] | slice) -> ContactProblem:
        """The sub-batch at `index` (fancy index or slice along B)."""
        return ContactProblem(
            normal_rows=self.normal_rows[index],
            tangent_rows=self.tangent_rows[index],
            normal_rhs=self.normal_rhs[index],
            tangent_rhs=self.tangent_rhs[index],
            active=self.active[index],
            support_offsets=self.support_offsets[index],
            support_friction=self.support_friction[index],
            mu_c=self.mu_c[index],
            length_scale_m=self.length_scale_m[index],
            smoothing=self.smoothing,
        )


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of the enumeration.

    Attributes:
        scan_points_per_support: grid points per support in the k = 2 root scan (3× this in all).
        max_roots_per_mode: roots kept per k = 2 mode; more set `truncated` (never silently).
        tol_velocity_m_s: slack on velocity inequalities and on k = 4 consistency [m/s].
        tol_force_N: slack on force inequalities [N].
        merge_tol_m_s: twists closer than this (ω scaled by the support radius) are one solution [m/s].
        residual_tol_N: candidates whose equilibrium residual exceeds this are discarded as unconverged [N].
        chunk: problems solved per vectorised chunk (bounds temporary memory).
    """

    scan_points_per_support: int = 32
    max_roots_per_mode: int = 4
    tol_velocity_m_s: float = 1e-9
    tol_force_N: float = 1e-9
    merge_tol_m_s: float = 1e-7
    residual_tol_N: float = 2.5e-9
    chunk: int = 256


DEFAULT_SETTINGS = SolverSettings()


@dataclass(frozen=True)
class ContactSolution:
    """One solution of one problem (a plain view of a `ContactSolutions` slot).

    Attributes:
        twist: (v_x, v_y, ω) [m/s, m/s, rad/s; world frame].
        lambda_n: normal forces [N]. For a statically indeterminate `stick/stick` solution, the minimum-norm
            member of the force family.
        lambda_t: tangential forces [N].
        modes: contact modes.
        lambda_n_range: per contact (min, max) normal force over the force family (a point when determinate).
        force_max: per contact largest |F| over the family [N] (inf if the family is unbounded).
    """

    twist: tuple[float, float, float]
    lambda_n: tuple[float, float]
    lambda_t: tuple[float, float]
    modes: tuple[ContactMode, ContactMode]
    lambda_n_range: tuple[tuple[float, float], tuple[float, float]]
    force_max: tuple[float, float]

    @property
    def indeterminate(self) -> bool:
        """Whether the contact forces form a family (only `stick/stick`)."""
        return any(hi - lo > 0.0 for lo, hi in self.lambda_n_range) or self.modes == (STICK, STICK)


@dataclass(frozen=True)
class ContactSolutions:
    """All candidate solutions of a batch; slot c of every sample holds the same mode pair.

    Attributes:
        valid: `(B, C)` slots that solve the problem.
        distinct: `(B, C)` valid slots that are not a duplicate (same twist) of an earlier slot.
        twist: `(B, C, 3)`.
        lambda_n, lambda_t: `(B, C, 2)` [N].
        lambda_n_min, lambda_n_max: `(B, C, 2)` normal-force range over the force family [N].
        force_max: `(B, C, 2)` largest contact force magnitude over the family [N].
        modes: `(C, 2)` mode pair of each slot.
        truncated: `(B,)` solutions may be missing: a k = 2 mode had more roots than `max_roots_per_mode`, or a
            single-contact minimisation did not converge. Counted by every caller, never silent.
        plane_twists: `(B, 4, 3)` single-contact plane minimisers; pass as `warm_start` to the next solve of
            nearby problems (the next time step) to save iterations. Results do not depend on it.
    """

    valid: B8
    distinct: B8
    twist: F64
    lambda_n: F64
    lambda_t: F64
    lambda_n_min: F64
    lambda_n_max: F64
    force_max: F64
    modes: I8
    truncated: B8
    plane_twists: F64

    def count(self) -> NDArray[np.int64]:
        """Number of distinct solutions per problem, `(B,)`."""
        return cast(NDArray[np.int64], np.sum(self.distinct, axis=-1).astype(np.int64))

    def solutions(self, b: int = 0) -> list[ContactSolution]:
        """The distinct solutions of problem `b`, in slot order."""
        out = []
        for c in np.flatnonzero(self.distinct[b]):
            out.append(
                ContactSolution(
                    twist=(
                        float(self.twist[b, c, 0]),
                        float(self.twist[b, c, 1]),
                        float(self.twist[b, c, 2]),
                    ),
                    lambda_n=(float(self.lambda_n[b, c, 0]), float(self.lambda_n[b, c, 1])),
                    lambda_t=(float(self.lambda_t[b, c, 0]), float(self.lambda_t[b, c, 1])),
                    modes=(ContactMode(int(self.modes[c, 0])), ContactMode(int(self.modes[c, 1]))),
                    lambda_n_range=(
                        (float(self.lambda_n_min[b, c, 0]), float(self.lambda_n_max[b, c, 0])),
                        (float(self.lambda_n_min[b, c, 1]), float(self.lambda_n_max[b, c, 1])),
                    ),
                    force_max=(float(self.force_max[b, c, 0]), float(self.force_max[b, c, 1])),
                )
            )
        return out


class ModeGroup(StrEnum):
    """The mode pairs solved together, by the rank k of their kinematic rows."""

    STICK_STICK = "k4"
    STICK_SLIDE = "k3"
    TWO_ROWS = "k2"  # slide + slide, stick + sep
    ONE_SLIDE = "k1"  # slide + sep
    FREE = "k0"  # sep + sep


ALL_GROUPS: frozenset[ModeGroup] = frozenset(ModeGroup)


def mode_group(modes: tuple[ContactMode, ContactMode]) -> ModeGroup:
    """The group that solves mode pair `modes`."""
    for group, members in (
        (ModeGroup.STICK_STICK, [(STICK, STICK)]),
        (ModeGroup.STICK_SLIDE, K3_PAIRS),
        (ModeGroup.TWO_ROWS, K2_PAIRS),
        (ModeGroup.ONE_SLIDE, K1_PAIRS),
    ):
        if modes in members:
            return group
    return ModeGroup.FREE


@functools.cache
def scan_tangents(per_support: int) -> F64:
    """tan β on the scan's uniform β grid of `per_support` points in (−π/2, π/2), shared by both solvers."""
    beta = (np.arange(per_support) + 0.5) / per_support * np.pi - 0.5 * np.pi
    return np.tan(beta)


# Step lengths tried when the full Newton step fails the Armijo test.
PLANE_STEP_LADDER = 0.25 ** np.arange(1, 26)


@dataclass(frozen=True)
class SlotLayout:
    """Where each group's candidates sit among a problem's slots (the order solutions are merged in).

    k = 4 first, then k = 3 (one slot per mode pair), k = 2 (`roots` slots per pair), k = 1, k = 0.
    """

    roots: int
    k4: int
    k3: int
    k2: int
    k1: int
    k0: int
    total: int


K3_START = 1
"""The first k = 3 slot (after the single k = 4 slot)."""
K2_START = K3_START + len(K3_PAIRS)
"""The first k = 2 slot."""
ROOT_SLACK = 2
"""Slots per k = 2 mode pair beyond `max_roots_per_mode` (a pair may keep up to max_roots + 2 candidates)."""


def slot_layout(max_roots: int) -> SlotLayout:
    """The slot layout for `max_roots_per_mode` (the kernels compute the same offsets from the same constants)."""
    roots = max_roots + ROOT_SLACK
    k1 = K2_START + len(K2_PAIRS) * roots
    k0 = k1 + len(K1_PAIRS)
    return SlotLayout(roots=roots, k4=0, k3=K3_START, k2=K2_START, k1=k1, k0=k0, total=k0 + 1)


@functools.cache
def slot_modes(max_roots: int) -> np.ndarray[Any, np.dtype[np.int8]]:
    """The mode pair of every slot, `(C, 2)`, in `slot_layout` order."""
    R = slot_layout(max_roots).roots
    pairs = [(STICK, STICK), *K3_PAIRS, *[m for m in K2_PAIRS for _ in range(R)], *K1_PAIRS, (SEP, SEP)]
    return np.array(pairs, dtype=np.int8)
