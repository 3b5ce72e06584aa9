"""Robust motion primitives (Table I) in the part's body frame (the part's own geometry is `geometry.part`).

Table I's columns are read as in docs/physics.md §1.3: robot j touches edge `vertex` at arc length `s_m` from that
vertex, P_j = v_k + s e_k; its centre starts at C_j = P_j − r n_in and it drives straight along
u_j = R(φ_j) n_in at speed v_j. Everything here is in the body frame (origin at the COM, axes of the drawing
frame), which is also the primitive's start frame when the part is at its planned pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from geometry.linalg import F64, cross2, rot2
from geometry.part import PartGeometry
from geometry.polygon import I64
from messages.scenario import PrimitiveSpec, Scenario


@dataclass(frozen=True)
class PrimitiveGeometry:
    """A primitive's contacts and robot lines in the body frame.

    Attributes:
        name: primitive name.
        kind: `translation` or `rotation`.
        edges: `(2,)` edge index touched by each robot.
        arcs: `(2,)` arc length of each contact from its edge's start vertex [m].
        edge_lengths: `(2,)` lengths of those edges [m].
        points: `(2, 2)` contact points P_j [m].
        normals: `(2, 2)` inward normals of the touched edges.
        edge_directions: `(2, 2)` unit directions of the touched edges.
        headings: `(2, 2)` unit robot headings u_j.
        speeds: `(2,)` robot speeds [m/s].
        start_centres: `(2, 2)` robot centres at the start, tangent to the part [m].
        distance_m: default robot travel [m].
    """

    name: str
    kind: str
    edges: I64
    arcs: F64
    edge_lengths: F64
    points: F64
    normals: F64
    edge_directions: F64
    headings: F64
    speeds: F64
    start_centres: F64
    distance_m: float

    @property
    def speed(self) -> float:
        """The faster robot's speed v [m/s]: a primitive's distance d is that robot's travel.

        The robots of a primitive may drive at different speeds (a rotation whose outer robot runs faster, or
        a pivot whose robot holds still while the other pushes); both drive for the same time d / v, robot j
        covering d v_j / v (`travel_fractions`).
        """
        return float(np.max(self.speeds))

    @property
    def travel_fractions(self) -> F64:
        """`(2,)` each robot's travel as a share of d: v_j / v (1 for both when the speeds are equal)."""
        return self.speeds / self.speed

    @property
    def push_direction(self) -> F64:
        """Unit direction of a translation (the common heading)."""
        d = self.headings[0] + self.headings[1]
        return cast(F64, d / np.hypot(*d))

    @property
    def rotation_sign(self) -> float:
        """+1 for a counter-clockwise rotation primitive, −1 for clockwise (sign of the robots' couple)."""
        couple = float(np.sum(cross2(self.points, self.headings)))
        return 1.0 if couple > 0.0 else -1.0

    def duration_s(self, distance_m: float) -> float:
        """Time for the faster robot to drive `distance_m` [s]."""
        return distance_m / self.speed


def primitive_geometry(part: PartGeometry, spec: PrimitiveSpec, robot_radius_m: float) -> PrimitiveGeometry:
    """Body-frame geometry of one Table I row."""
    e = part.edges
    idx = np.array([r.vertex for r in spec.robots])
    arcs = np.array([r.s_m for r in spec.robots])
    points = e.start[idx] + arcs[:, None] * e.direction[idx]
    normals = e.inward_normal[idx]
    phis = np.array([r.phi_rad for r in spec.robots])
    headings = np.einsum("jab,jb->ja", rot2(phis), normals)
    return PrimitiveGeometry(
        name=spec.name,
        kind=spec.kind,
        edges=idx.astype(np.int64),
        arcs=arcs,
        edge_lengths=e.length[idx],
        points=points,
        normals=normals,
        edge_directions=e.direction[idx],
        headings=headings,
        speeds=np.array([r.v_m_s for r in spec.robots]),
        start_centres=points - robot_radius_m * normals,
        distance_m=spec.distance_m,
    )


def scenario_primitive(scenario: Scenario, name: str) -> tuple[PartGeometry, PrimitiveGeometry]:
    """Part and primitive geometry for primitive `name` of `scenario`.

    Raises:
        KeyError: no such primitive (the message lists the valid names).
    """
    part = PartGeometry.from_spec(scenario.part)
    return part, primitive_geometry(part, scenario.primitive(name), scenario.robot.radius_m)
