"""From a world state (part pose, robot disks and velocities) to the solver's `ContactProblem`.

Contact geometry (docs/physics.md §2.4): for each robot centre C the closest point P of the part boundary gives
gap = |P − C| − r and the inward normal n = (P − C)/|P − C| (robot → part); at a corner this is
automatically the vertex normal. Contacts with gap < `contact_gap_m` are active and carry the Baumgarte-like
term gap/h, which keeps the disks tangent while time stepping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.linalg import F64, rot2
from geometry.polygon import B8, I64, closest_boundary_points
from geometry.se2 import transform_points
from sim_backend.mechanics.compiled_problem import geometry_batch, problem_batch
from sim_backend.mechanics.contact_types import ContactProblem


@dataclass(frozen=True)
class ContactGeometry:
    """Robot–part contact geometry, batched.

    Attributes:
        gap: `(B, 2)` distance between robot disk and part [m] (negative: overlap).
        point: `(B, 2, 2)` closest point on the part boundary [m; world frame].
        normal: `(B, 2, 2)` unit inward normal, robot → part (world frame).
        edge: `(B, 2)` index of the part edge holding the closest point.
        arc: `(B, 2)` arc length of the closest point from that edge's start vertex [m].
        centre_inside: `(B, 2)` robot centre inside the part polygon (a broken state).
    """

    gap: F64
    point: F64
    normal: F64
    edge: I64
    arc: F64
    centre_inside: B8


def contact_geometry(part_pose: F64, vertices_body: F64, robot_centres: F64, radius_m: float) -> ContactGeometry:
    """Closest-point contact geometry of two robot disks against the part (compiled; bit-identical to
    `contact_geometry_reference`).

    Args:
        part_pose: `(B, 3)` part poses (x, y, theta) [m, m, rad].
        vertices_body: `(n, 2)` or `(B, n, 2)` part vertices [m; body frame, COM at origin].
        robot_centres: `(B, 2, 2)` robot centres [m; world frame].
        radius_m: robot radius [m].
    """
    pose = _full(part_pose, (len(part_pose), 3))
    verts = np.ascontiguousarray(vertices_body, dtype=np.float64)
    if verts.ndim == 2:
        verts = verts[None]
    B = pose.shape[0]
    if verts.shape[0] not in (1, B):  # the kernel reads polygon 0 or polygon b: nothing else may reach it
        msg = f"vertices_body of shape {verts.shape} do not broadcast against {B} poses"
        raise ValueError(msg)
    centres = _full(robot_centres, (B, *robot_centres.shape[1:]))
    m = centres.shape[1]
    gap = np.empty((B, m))
    point = np.empty((B, m, 2))
    normal = np.empty((B, m, 2))
    edge = np.empty((B, m), dtype=np.int64)
    arc = np.empty((B, m))
    inside = np.empty((B, m), dtype=np.bool_)
    geometry_batch(verts, pose, centres, radius_m, gap, point, normal, edge, arc, inside)
    return ContactGeometry(gap=gap, point=point, normal=normal, edge=edge, arc=arc, centre_inside=inside)


def contact_geometry_reference(
    part_pose: F64, vertices_body: F64, robot_centres: F64, radius_m: float
) -> ContactGeometry:
    """`contact_geometry` in numpy: the definition the compiled kernel is tested against.

    Args:
        part_pose: `(B, 3)` part poses (x, y, theta) [m, m, rad].
        vertices_body: `(n, 2)` or `(B, n, 2)` part vertices [m; body frame, COM at origin].
        robot_centres: `(B, 2, 2)` robot centres [m; world frame].
        radius_m: robot radius [m].
    """
    verts = transform_points(part_pose, np.broadcast_to(vertices_body, part_pose.shape[:1] + vertices_body.shape[-2:]))
    cp = closest_boundary_points(verts, robot_centres)
    delta = cp.point - robot_centres
    dist = np.maximum(cp.distance, 1e-15)
    normal = delta / dist[..., None]
    # A centre inside the part sees the boundary behind it: the push direction is the reverse.
    normal = np.where(cp.inside[..., None], -normal, normal)
    gap = np.where(cp.inside, -cp.distance, cp.distance) - radius_m
    return ContactGeometry(gap=gap, point=cp.point, normal=normal, edge=cp.edge, arc=cp.arc, centre_inside=cp.inside)


def build_problem(
    part_pose: F64,
    geometry: ContactGeometry,
    robot_velocities: F64,
    supports_body: F64,
    support_friction_N: F64,
    mu_c: F64,
    *,
    contact_gap_m: float,
    smoothing: float,
    length_scale_m: float,
    dt_s: float | None,
    robot_spins: F64 | None = None,
    robot_radius_m: float = 0.0,
) -> ContactProblem:
    """Assemble the batched `ContactProblem` (compiled; bit-identical to `build_problem_reference`, whose
    docstring describes the arguments)."""
    B, m = geometry.gap.shape
    pose = _full(part_pose, (B, 3))
    vel = _full(robot_velocities, (B, m, 2))
    sup = _full(supports_body, (B, *supports_body.shape[1:]))
    spins = _NO_SPINS if robot_spins is None else _full(robot_spins, (B, m))
    N = np.empty((B, m, 3))
    T = np.empty((B, m, 3))
    bn = np.empty((B, m))
    bt = np.empty((B, m))
    active = np.empty((B, m), dtype=np.bool_)
    offsets = np.empty(sup.shape)
    length = np.empty(B)
    problem_batch(
        pose,
        # A ContactGeometry's arrays are float64 of one (B, m) layout by construction; numba takes any strides.
        geometry.point,
        geometry.normal,
        geometry.gap,
        vel,
        sup,
        spins,
        robot_spins is not None,
        robot_radius_m,
        0.0 if dt_s is None else dt_s,
        dt_s is not None,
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
    return ContactProblem(
        normal_rows=N,
        tangent_rows=T,
        normal_rhs=bn,
        tangent_rhs=bt,
        active=active,
        support_offsets=offsets,
        support_friction=support_friction_N,
        mu_c=mu_c,
        length_scale_m=length,
        smoothing=smoothing,
    )


# The kernel's `spins` argument when there are none (never read): one typed signature either way.
_NO_SPINS = np.zeros((1, 1))


def _full(a: F64, shape: tuple[int, ...]) -> F64:
    """`a` as a C-contiguous float64 array of `shape` (the kernels index every sample; numpy broadcasts)."""
    out = np.ascontiguousarray(a, dtype=np.float64)
    if out.shape != shape:
        out = np.ascontiguousarray(np.broadcast_to(out, shape), dtype=np.float64)
    return out


def build_problem_reference(
    part_pose: F64,
    geometry: ContactGeometry,
    robot_velocities: F64,
    supports_body: F64,
    support_friction_N: F64,
    mu_c: F64,
    *,
    contact_gap_m: float,
    smoothing: float,
    length_scale_m: float,
    dt_s: float | None,
    robot_spins: F64 | None = None,
    robot_radius_m: float = 0.0,
) -> ContactProblem:
    """`build_problem` in numpy: the definition the compiled kernel is tested against.

    Args:
        part_pose: `(B, 3)` part poses.
        geometry: contact geometry at those poses.
        robot_velocities: `(B, 2, 2)` robot velocities [m/s; world frame].
        supports_body: `(B, 3, 2)` support points [m; body frame, from the COM].
        support_friction_N: `(B, 3)` μ_s w_i [N].
        mu_c: `(B,)` robot–part friction coefficients.
        contact_gap_m: contacts closer than this are active [m].
        smoothing: dimensionless ε of the regularised support friction.
        length_scale_m: L of the regulariser's twist norm (the part's circumradius about the COM) [m].
        dt_s: time step for the gap/h term; None for an instantaneous problem (gap ignored).
        robot_spins: `(B, 2)` robot spin rates [rad/s], or None for robots that translate only. A spinning
            disk's surface moves at ω r along the tangent at the contact.
        robot_radius_m: robot radius, needed with `robot_spins` [m].
    """
    n = geometry.normal
    t = np.stack((-n[..., 1], n[..., 0]), axis=-1)  # t = J n
    lever = geometry.point - part_pose[:, None, :2]
    n_mom = lever[..., 0] * n[..., 1] - lever[..., 1] * n[..., 0]
    t_mom = lever[..., 0] * t[..., 1] - lever[..., 1] * t[..., 0]
    N = np.concatenate((n, n_mom[..., None]), axis=-1)
    T = np.concatenate((t, t_mom[..., None]), axis=-1)
    bn = np.sum(n * robot_velocities, axis=-1)
    if dt_s is not None:
        bn = bn - geometry.gap / dt_s
    bt = np.sum(t * robot_velocities, axis=-1)
    if robot_spins is not None:
        # Surface velocity of the disk at the contact: ω J (r n) = ω r t.
        bt = bt + robot_spins * robot_radius_m
    offsets = np.einsum("bij,bkj->bki", rot2(part_pose[:, 2]), supports_body)
    return ContactProblem(
        normal_rows=N,
        tangent_rows=T,
        normal_rhs=bn,
        tangent_rhs=bt,
        active=geometry.gap < contact_gap_m,
        support_offsets=offsets,
        support_friction=support_friction_N,
        mu_c=mu_c,
        length_scale_m=np.full(part_pose.shape[0], length_scale_m),
        smoothing=smoothing,
    )
