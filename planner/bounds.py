"""Reachable-set bounds of the robust primitives (paper §IV-C, Eqs. 12–17; docs/physics.md §4).

A bound is a box B(d) = [x_lo, x_hi] × [y_lo, y_hi] × [θ_lo, θ_hi] holding the part's true final pose in the
primitive's start frame: the planned (sensed) body frame at the start, so it includes the sensing errors
E_t, E_θ of the start pose. Two forms are offered:

`printed` evaluates the equations exactly as printed, with the undefined symbols read as in docs/physics.md §4:
Δd_j = `bounds.ratchet_m`, γ_j the angle between edge j and the push, d_s the contacts' separation across
the push, d_h their separation along the pushed edges, c_j = |COM − P_j| and α_j the angle of COM − P_j.

`corrected` (the default) repairs what does not hold:
- Eq. 12's ceiling is the number of complete rolling/sliding switching cycles, ⌈E_v,rel d / (4 E_d v)⌉ (the
  printed ⌈E_d d / (4 E_d v)⌉ = ⌈d/4v⌉ has units of seconds); the slip per cycle Δd follows from the
  contact geometry instead of being left undefined (the simpler reading Δd = E_d, docs/physics.md §4.2, is not
  conservative for contacts staggered along the push: see `translation_box`), and the lateral offset also gets the
  part's rotation about its contacts and each robot's own lateral tracking error E_d/2.
- Eq. 13 uses each robot's tracking error E_d/2 (not E_d) plus the start-pose error E_t and an overshoot
  allowance δ_os, and the COM's along-push swing from the same rotation.
- Eq. 14 is kept: the lead of one robot over the other is bounded by E_d across a separation that sliding
  can shrink to d_s − E_d, plus E_θ for the start orientation.
- Eqs. 15–17 (rotations) are replaced by the rigid kinematics of two disks on two parallel, facing edges
  (docs/physics.md §2.4: θ = ψ − acos(W/|D|)), swept over the start-pose errors and both robots' tracking errors,
  with the contacts anywhere on their edges away from the ends (Φ keeps them there).

Every corrected bound is checked against the Monte Carlo rollouts of the mechanics (`tandem verify`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64, cross2, rot2
from geometry.part import PartGeometry
from messages.scenario import BoundsForm, Scenario
from planner.errors import BoundsError
from planner.primitives import PrimitiveGeometry


@dataclass(frozen=True)
class Box:
    """A box of poses in the primitive's start frame, its position axes turned by `frame_rad`.

    A translation's box is a rectangle along its push and across it; for a push along a body axis that is the
    start frame's own axes (`frame_rad` = 0), for one along any other direction (a triangle's hypotenuse) the
    rectangle is kept in the push frame, since an axis-aligned box around it would be up to √2 wider across the
    push and leave a tracking tube the rectangle fits.

    Attributes:
        x: (lo, hi) along the frame's first axis [m].
        y: (lo, hi) along its second axis [m].
        theta: (lo, hi) [rad].
        frame_rad: the frame's first axis, CCW from the start frame's x axis [rad].
    """

    x: tuple[float, float]
    y: tuple[float, float]
    theta: tuple[float, float]
    frame_rad: float = 0.0

    def in_frame(self, poses: F64) -> F64:
        """Start-frame poses `(N, 3)` as (x, y, θ) in the box's frame."""
        if self.frame_rad == 0.0:
            return poses
        c, s = math.cos(self.frame_rad), math.sin(self.frame_rad)
        out = poses.copy()
        out[:, 0] = c * poses[:, 0] + s * poses[:, 1]
        out[:, 1] = -s * poses[:, 0] + c * poses[:, 1]
        return out

    def to_start(self, x: float, y: float) -> tuple[float, float]:
        """A point of the box's frame in the start frame."""
        if self.frame_rad == 0.0:
            return x, y
        c, s = math.cos(self.frame_rad), math.sin(self.frame_rad)
        return c * x - s * y, s * x + c * y

    def corners(self) -> F64:
        """The 8 corners `(8, 3)` as start-frame poses."""
        return np.array([(*self.to_start(x, y), t) for x in self.x for y in self.y for t in self.theta])

    def centre(self) -> tuple[float, float, float]:
        """The box's centre as a start-frame pose."""
        x, y = self.to_start(0.5 * (self.x[0] + self.x[1]), 0.5 * (self.y[0] + self.y[1]))
        return x, y, 0.5 * (self.theta[0] + self.theta[1])

    def contains(self, poses: F64, tol: float = 1e-9) -> NDArray[np.bool_]:
        """`(N,)` whether each pose `(N, 3)` lies in the box (with a rounding tolerance)."""
        framed = self.in_frame(poses)
        ok = np.ones(poses.shape[0], dtype=bool)
        for axis, (lo, hi) in enumerate((self.x, self.y, self.theta)):
            ok &= (framed[:, axis] >= lo - tol) & (framed[:, axis] <= hi + tol)
        return ok

    def to_json(self) -> dict[str, Any]:
        """{"x": [lo, hi], "y": [lo, hi], "theta_deg": [lo, hi], "frame_deg": angle of its x axis}."""
        return {
            "x": [self.x[0], self.x[1]],
            "y": [self.y[0], self.y[1]],
            "theta_deg": [math.degrees(self.theta[0]), math.degrees(self.theta[1])],
            "frame_deg": math.degrees(self.frame_rad),
        }


@dataclass(frozen=True)
class TranslationTerms:
    """The geometric quantities of Eqs. 12–14 for one translation primitive (push frame: along u, across l).

    Attributes:
        separation_m: d_s, contact separation across the push [m].
        stagger_m: a, contact separation along the push (0 when both touch one edge) [m].
        sin_gamma: `(2,)` |sin γ_j| of each pushed edge relative to the push.
        com_lead_m: `(2,)` ℓ_j, distance of the COM ahead of contact j along the push [m].
        com_offset_m: `(2,)` COM offset from contact j across the push [m].
        slip_room_m: (negative, positive) room for the contacts to slip together across the push before one
            comes within the vertex clearance of an edge end [m] (≥ 0 each).
    """

    separation_m: float
    stagger_m: float
    sin_gamma: F64
    com_lead_m: F64
    com_offset_m: F64
    slip_room_m: tuple[float, float]


def translation_terms(prim: PrimitiveGeometry, vertex_clearance_m: float) -> TranslationTerms:
    """d_s, a, γ_j, the COM's position relative to the contacts, and the contacts' slip room."""
    u = prim.push_direction
    lateral = np.array([-u[1], u[0]])
    rel = prim.points[0] - prim.points[1]
    com_rel = -prim.points  # COM (origin) − P_j
    lo, hi = -np.inf, np.inf
    for j in range(2):
        rate = float(prim.edge_directions[j] @ lateral)  # arc change per unit lateral slip
        if abs(rate) < 1e-9:
            continue
        ends = sorted(
            (
                (vertex_clearance_m - prim.arcs[j]) / rate,
                (prim.edge_lengths[j] - vertex_clearance_m - prim.arcs[j]) / rate,
            )
        )
        lo, hi = max(lo, ends[0]), min(hi, ends[1])
    return TranslationTerms(
        separation_m=abs(float(rel @ lateral)),
        stagger_m=abs(float(rel @ u)),
        sin_gamma=np.abs(cross2(prim.edge_directions, u[None, :])),
        com_lead_m=com_rel @ u,
        com_offset_m=com_rel @ lateral,
        slip_room_m=(max(0.0, -float(lo)), max(0.0, float(hi))),
    )


def switching_cycles(scenario: Scenario, prim: PrimitiveGeometry, distance_m: float, form: BoundsForm) -> int:
    """The ceiling of Eq. 12.

    Printed: ⌈E_d d / (4 E_d v)⌉ (literally ⌈d/4v⌉, a number of seconds). Corrected: the number of complete
    rolling/sliding switching cycles, ⌈E_v,rel d / (4 E_d v)⌉: over the push (duration d/v) the robots'
    relative position error travels at most E_v,rel d/v, and one cycle 0 → E_d → 0 → −E_d → 0 needs 4 E_d.
    E_v bounds each robot's velocity error (§V-A), so the relative error rate is E_v,rel = 2 E_v.
    """
    er = scenario.errors
    v = prim.speed
    if er.E_d_m == 0.0:
        return 0
    rate = er.E_d_m if form == "printed" else 2.0 * er.E_v_m_s
    return max(0, math.ceil(rate * distance_m / (4.0 * er.E_d_m * v) - 1e-12))


def translation_box(scenario: Scenario, prim: PrimitiveGeometry, distance_m: float, form: BoundsForm) -> Box:
    """Eqs. 12–14 for a translation primitive, as a box in the start frame.

    The corrected lateral bound (Eq. 12) adds, to the start-pose error E_t:
    - each robot's lateral tracking error E_d/2;
    - the COM's swing ℓ sin Δθ + o (1 − cos Δθ) when the part turns by Δθ ≤ atan(E_d/(d_s − E_d)) about its
      contacts (ℓ, o: COM offsets along and across the push);
    - the ratchet slip Δd·N, N the switching cycles, Δd = 2 k E_d the slip of one cycle: the contacts' arc
      difference changes by k = sqrt(1 + (a/d_s)²) per unit of relative robot displacement (a: the contacts'
      stagger along the push), and each cycle moves it through 4 E_d, half of which can slip one contact;
      never more than half the arc difference's total travel, k·E_v,rel·d/(2v) (so short pushes get short
      bounds), and capped, on each side, by the room the contacts have on their edges (Φ keeps them ≥ the
      vertex clearance from the ends) widened by k E_d for the contacts' differential slip.

    Raises:
        BoundsError: the contacts' separation across the push is not larger than E_d (Eq. 14 undefined).
    """
    er, bd = scenario.errors, scenario.bounds
    terms = translation_terms(prim, scenario.phi.vertex_clearance_m)
    d_s = terms.separation_m
    if d_s <= er.E_d_m:
        msg = f"{prim.name}: contact separation d_s = {d_s:.3f} m must exceed E_d = {er.E_d_m} m for Eq. 14"
        raise BoundsError(msg)
    turn = math.atan(er.E_d_m / (d_s - er.E_d_m))
    theta = er.E_theta_rad + turn
    cycles = switching_cycles(scenario, prim, distance_m, form)
    sin_gamma = float(np.max(terms.sin_gamma))
    if form == "printed":
        along = (distance_m - er.E_d_m, distance_m + er.E_d_m)
        lat = bd.ratchet_m * sin_gamma * cycles + er.E_t_m
        return _push_frame_box(prim.push_direction, along, (-lat, lat), (-theta, theta))
    k = math.hypot(1.0, terms.stagger_m / d_s)
    # N whole cycles of slip Δd = 2 k E_d, but never more than the relative travel itself allows.
    travel = 2.0 * er.E_v_m_s * prim.duration_s(distance_m)
    ratchet = min(2.0 * k * er.E_d_m * cycles, 0.5 * k * travel) * sin_gamma
    slip_neg = min(ratchet, terms.slip_room_m[0] + k * er.E_d_m)
    slip_pos = min(ratchet, terms.slip_room_m[1] + k * er.E_d_m)
    lead = float(np.max(np.abs(terms.com_lead_m)))
    offset = float(np.max(np.abs(terms.com_offset_m)))
    swing_lat = lead * math.sin(turn) + offset * (1.0 - math.cos(turn))
    swing_along = offset * math.sin(turn) + lead * (1.0 - math.cos(turn))
    cos_gamma = math.sqrt(max(0.0, 1.0 - sin_gamma**2))
    base = er.E_t_m + 0.5 * er.E_d_m
    slack = base + bd.overshoot_m + swing_along + cos_gamma * max(slip_neg, slip_pos)
    along = (distance_m - slack, distance_m + slack)
    lateral = (-(base + swing_lat + slip_neg), base + swing_lat + slip_pos)
    return _push_frame_box(prim.push_direction, along, lateral, (-theta, theta))


def _push_frame_box(
    u: F64, along: tuple[float, float], lateral: tuple[float, float], theta: tuple[float, float]
) -> Box:
    """The start-frame box of a box given along the push direction u and across it: axis-aligned for a push
    along a body axis, else in the push frame."""
    if abs(float(u[0])) > 1e-12 and abs(float(u[1])) > 1e-12:
        return Box(x=along, y=lateral, theta=theta, frame_rad=math.atan2(float(u[1]), float(u[0])))
    lat_dir = np.array([-u[1], u[0]])
    corners = np.array([a * u + b * lat_dir for a in along for b in lateral])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return Box(x=(float(lo[0]), float(hi[0])), y=(float(lo[1]), float(hi[1])), theta=theta)


@dataclass(frozen=True)
class RotationTerms:
    """The geometric quantities of Eqs. 15–17 for one rotation primitive.

    Attributes:
        along_m: d_h, contact separation along the pushed edges at the start [m].
        across_m: d_s, contact separation along the edge normal (the edges' distance) [m].
        com_distance_m: `(2,)` c_j = |COM − P_j| [m].
        com_angle_rad: `(2,)` α_j, the angle of COM − P_j [rad].
    """

    along_m: float
    across_m: float
    com_distance_m: F64
    com_angle_rad: F64


def rotation_terms(prim: PrimitiveGeometry) -> RotationTerms:
    """d_h, d_s, c_j and α_j of Eqs. 16–17."""
    rel = prim.points[1] - prim.points[0]
    e = prim.edge_directions[0]
    n = prim.normals[0]
    com_rel = -prim.points
    return RotationTerms(
        along_m=abs(float(rel @ e)),
        across_m=abs(float(rel @ n)),
        com_distance_m=np.hypot(com_rel[:, 0], com_rel[:, 1]),
        com_angle_rad=np.arctan2(com_rel[:, 1], com_rel[:, 0]),
    )


def rotation_box_printed(scenario: Scenario, prim: PrimitiveGeometry, distance_m: float) -> Box:
    """Eqs. 15–17 as printed (mirrored for a clockwise primitive).

    Raises:
        BoundsError: d_s ≤ E_d, where Eq. 16 is undefined.
    """
    er = scenario.errors
    terms = rotation_terms(prim)
    d_h, d_s, e_d = terms.along_m, terms.across_m, er.E_d_m
    if d_s <= e_d:
        msg = f"{prim.name}: contact separation d_s = {d_s:.3f} m must exceed E_d for Eq. 16"
        raise BoundsError(msg)
    dtheta = (
        math.atan((2.0 * distance_m + d_h + e_d) / (d_s - e_d)) - math.atan((d_h - e_d) / (d_s + e_d)) + er.E_theta_rad
    )
    c, alpha, e_th = terms.com_distance_m, terms.com_angle_rad, er.E_theta_rad
    y_lo = float(-c[1] * (math.sin(alpha[1] + e_th) - math.sin(alpha[1] - dtheta - e_th)) - er.E_t_m)
    y_hi = float(c[0] * (math.sin(alpha[0] + e_th) - math.sin(alpha[0] - dtheta - e_th)) + er.E_t_m)
    x = (-distance_m - e_d, distance_m + e_d)
    if prim.rotation_sign > 0:
        return Box(x=x, y=(min(y_lo, y_hi), max(y_lo, y_hi)), theta=(-e_th, dtheta))
    return Box(x=x, y=(min(y_lo, y_hi), max(y_lo, y_hi)), theta=(-dtheta, e_th))


def _sweep_grid(count: int) -> F64:
    return np.linspace(-1.0, 1.0, count)


def two_disk_orientation(prim: PrimitiveGeometry, robot_radius_m: float, relative: F64) -> F64:
    """Part orientation [rad] for robot centre offsets C2 − C1 `(N, 2)`, both disks touching their edges.

    The two pushed edges are parallel and face each other, so (C2 − C1)·n1(θ) = W_c + 2r fixes θ
    (docs/physics.md §2.4); the branch is the one with θ = 0 at the primitive's nominal start.
    """
    n1 = prim.normals[0]
    width = float((prim.points[1] - prim.points[0]) @ n1) + 2.0 * robot_radius_m
    nu = math.atan2(n1[1], n1[0])
    psi = np.arctan2(relative[:, 1], relative[:, 0])
    cosv = np.clip(width / np.hypot(relative[:, 0], relative[:, 1]), -1.0, 1.0)
    d0 = prim.start_centres[1] - prim.start_centres[0]
    branch = 1.0 if (nu - math.atan2(d0[1], d0[0]) + math.pi) % (2 * math.pi) - math.pi > 0 else -1.0
    theta = psi - nu + branch * np.arccos(cosv)
    wrapped: F64 = (theta + math.pi) % (2.0 * math.pi) - math.pi
    return wrapped


def nominal_rotation(prim: PrimitiveGeometry, robot_radius_m: float, distances_m: F64) -> F64:
    """Nominal part rotation [rad] after robot travel d of a rotation primitive (rigid two-disk kinematics)."""
    t = np.asarray(distances_m, dtype=np.float64)[:, None] / prim.speed
    c1 = prim.start_centres[0] + t * (prim.speeds[0] * prim.headings[0])
    c2 = prim.start_centres[1] + t * (prim.speeds[1] * prim.headings[1])
    return two_disk_orientation(prim, robot_radius_m, c2 - c1)


def facing_edges(prim: PrimitiveGeometry) -> bool:
    """The two pushed edges are parallel and face each other (the corrected rotation bound needs it)."""
    n1, n2 = prim.normals
    return float(np.hypot(*(n1 + n2))) <= 1e-6


def rotation_kinematics(
    scenario: Scenario, part: PartGeometry, prim: PrimitiveGeometry, distance_m: float, resolution: int = 1
) -> tuple[F64, F64]:
    """Part orientations and admissible COM positions of the rigid two-disk kinematics at travel d.

    Both robots touch their (parallel, facing) edges at every instant, so the part orientation follows from
    the robot centres alone: (C2 − C1)·n1(θ) = W_c + 2r. The robots start tangent to the true part (placed
    by the plan, slid along their headings) and then drive their lines with tracking errors |δ_j| ≤ E_d/2;
    the COM follows from contact 1's position on its edge, kept where both contacts are on their edges at
    least the vertex clearance from the ends.

    Returns:
        (θ `(M,)` [rad], COM positions `(K, 2)` [m]), in the start frame.

    Raises:
        BoundsError: the two pushed edges are not parallel and facing each other.
    """
    er = scenario.errors
    r = scenario.robot.radius_m
    clear = scenario.phi.vertex_clearance_m
    n1, n2 = prim.normals
    if not facing_edges(prim):
        msg = (
            f"{prim.name}: the corrected rotation bound needs the two pushed edges parallel and facing each "
            f"other (normals {n1.round(4).tolist()} and {n2.round(4).tolist()})"
        )
        raise BoundsError(msg)
    # The extremes lie on the boundary of each error set: sample the boundaries (and the centre).
    dth = er.E_theta_rad * _sweep_grid(8 * resolution + 1)
    ang = np.linspace(0.0, 2.0 * math.pi, 16 * resolution, endpoint=False)
    ring = np.stack((np.cos(ang), np.sin(ang)), axis=-1)
    dp = np.concatenate((np.zeros((1, 2)), er.E_t_m * ring), axis=0)
    # Start: the true part at (dp, dth); each robot slides along u_j onto its edge line.
    starts = []
    for th in dth:
        R = rot2(th)
        for p in dp:
            cs = []
            for j in range(2):
                nj = R @ prim.normals[j]
                qj = p + R @ prim.points[j]
                c0 = prim.start_centres[j]
                s = (-r - (c0 - qj) @ nj) / (prim.headings[j] @ nj)
                cs.append(c0 + s * prim.headings[j])
            starts.append(cs)
    start = np.array(starts)  # (S, 2, 2)
    travel = prim.speeds[:, None] * prim.headings * prim.duration_s(distance_m)
    band = np.concatenate((np.zeros((1, 2)), 0.5 * er.E_d_m * ring), axis=0)
    c1 = (start[:, 0] + travel[0])[:, None, None, :] + band[None, :, None, :]
    c2 = (start[:, 1] + travel[1])[:, None, None, :] + band[None, None, :, :]
    d = (c2 - c1).reshape(-1, 2)
    c1 = np.broadcast_to(c1, (start.shape[0], band.shape[0], band.shape[0], 2)).reshape(-1, 2)
    theta = two_disk_orientation(prim, r, d)
    # COM: contact 1 anywhere on its edge (away from the ends) with contact 2 on its edge too.
    e1, e2 = prim.edge_directions
    len1, len2 = prim.edge_lengths
    v1 = prim.points[0] - prim.arcs[0] * e1
    v2 = prim.points[1] - prim.arcs[1] * e2
    s1 = np.linspace(clear, len1 - clear, 24 * resolution)
    R = rot2(theta)  # (M, 2, 2)
    contact1 = c1 + r * np.einsum("mij,j->mi", R, n1)
    body1 = v1[None, :] + s1[:, None] * e1[None, :]  # (S1, 2)
    com = contact1[:, None, :] - np.einsum("mij,sj->msi", R, body1)  # (M, S1, 2)
    c2_all = c1 + d
    contact2 = c2_all + r * np.einsum("mij,j->mi", R, n2)
    body2 = np.einsum("mji,msj->msi", R, contact2[:, None, :] - com)
    s2 = (body2 - v2) @ e2
    ok = (s2 >= clear) & (s2 <= len2 - clear)
    return theta, com[ok]


def rotation_box_corrected(scenario: Scenario, part: PartGeometry, prim: PrimitiveGeometry, distance_m: float) -> Box:
    """The kinematic reachable set of a rotation primitive, as a box.

    Raises:
        BoundsError: the pushed edges are not parallel and facing, or no admissible pose exists at this
            distance (the contacts would have left their edges).
    """
    theta, com = rotation_kinematics(scenario, part, prim, distance_m)
    if com.size == 0:
        msg = f"{prim.name}: at d = {distance_m} m no pose keeps both contacts on their edges"
        raise BoundsError(msg)
    return Box(
        x=(float(com[:, 0].min()), float(com[:, 0].max())),
        y=(float(com[:, 1].min()), float(com[:, 1].max())),
        theta=(float(theta.min()), float(theta.max())),
    )


def reachable_box(
    scenario: Scenario,
    part: PartGeometry,
    prim: PrimitiveGeometry,
    distance_m: float,
    form: BoundsForm | None = None,
) -> Box:
    """The reachable-set box of `prim` after robot travel `distance_m` (form: the scenario's by default).

    Raises:
        BoundsError: the bound is undefined for this geometry or distance.
    """
    form = form or scenario.bounds.form
    if prim.kind == "translation":
        return translation_box(scenario, prim, distance_m, form)
    if form == "printed":
        return rotation_box_printed(scenario, prim, distance_m)
    return rotation_box_corrected(scenario, part, prim, distance_m)
