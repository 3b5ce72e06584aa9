"""The part's derived geometry in its body frame (origin at the centre of mass, axes of the drawing frame)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from geometry.linalg import F64
from geometry.polygon import EdgeFrames, edge_frames, radius_of_gyration, signed_area


class PartSpecLike(Protocol):
    """What `PartGeometry.from_spec` reads of a part specification (`messages.scenario.PartSpec`)."""

    @property
    def vertices_m(self) -> tuple[tuple[float, float], ...]: ...
    @property
    def com_m(self) -> tuple[float, float]: ...
    @property
    def mass_kg(self) -> float: ...


@dataclass(frozen=True)
class PartGeometry:
    """Derived geometry of the part.

    Attributes:
        vertices: `(n, 2)` vertices [m; body frame].
        edges: per-edge frames in the body frame.
        mass_kg: mass [kg].
        area_m2: area [m²].
        radius_of_gyration_m: ρ_g about the COM [m] (the R of Eq. 8).
        circumradius_m: largest vertex distance from the COM [m].
    """

    vertices: F64
    edges: EdgeFrames
    mass_kg: float
    area_m2: float
    radius_of_gyration_m: float
    circumradius_m: float

    @classmethod
    def from_spec(cls, spec: PartSpecLike) -> PartGeometry:
        """Body-frame geometry of a part specification."""
        v = np.array(spec.vertices_m, dtype=np.float64) - np.array(spec.com_m)
        return cls(
            vertices=v,
            edges=edge_frames(v),
            mass_kg=spec.mass_kg,
            area_m2=abs(signed_area(v)),
            radius_of_gyration_m=radius_of_gyration(v, np.zeros(2)),
            circumradius_m=float(np.max(np.hypot(v[:, 0], v[:, 1]))),
        )
