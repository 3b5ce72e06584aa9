"""Collision checking of the part (grown by the room the robots need) and of robot disks against a workspace.

Geometry is built once (shapely, prepared); poses are checked in batches: vertex arrays are transformed with
numpy and tested with shapely's vectorised predicates (docs/libraries.md: ≈ 2 µs a pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon, box

from geometry.linalg import F64
from messages.scenario import WorkspaceSpec


@dataclass(frozen=True)
class Footprint:
    """A body-frame polygon (the part, possibly grown) as a vertex array, and its circumradius about the COM."""

    vertices: F64
    radius_m: float

    @classmethod
    def grown(cls, vertices_body: F64, grow_m: float) -> Footprint:
        """The polygon grown by `grow_m` with mitred corners (a convex-cornered, slightly larger outline)."""
        poly = Polygon(vertices_body)
        if grow_m > 0.0:
            poly = poly.buffer(grow_m, join_style="mitre", mitre_limit=2.0)
        coords = np.asarray(poly.exterior.coords, dtype=np.float64)[:-1]
        return cls(vertices=coords, radius_m=float(np.max(np.hypot(coords[:, 0], coords[:, 1]))))

    def at(self, poses: F64) -> F64:
        """World vertices `(N, M, 2)` of the footprint at poses `(N, 3)`."""
        c = np.cos(poses[:, 2])[:, None]
        s = np.sin(poses[:, 2])[:, None]
        x, y = self.vertices[None, :, 0], self.vertices[None, :, 1]
        return np.stack((poses[:, 0:1] + c * x - s * y, poses[:, 1:2] + s * x + c * y), axis=-1)


class WorkspaceChecker:
    """Obstacles and workspace walls, prepared for fast batched intersection tests."""

    def __init__(self, workspace: WorkspaceSpec, inflate_m: float = 0.0) -> None:
        """Build the blocked region: every obstacle, and everything outside the workspace rectangle, grown by
        `inflate_m` (half the check step makes sampled checks of a motion cover everything in between)."""
        xmin, ymin, xmax, ymax = workspace.bounds_m
        margin = 10.0 * max(xmax - xmin, ymax - ymin)
        outside = box(xmin - margin, ymin - margin, xmax + margin, ymax + margin).difference(
            box(xmin, ymin, xmax, ymax)
        )
        blocked = shapely.union_all([outside, *(Polygon(o.vertices_m) for o in workspace.obstacles)])
        if inflate_m > 0.0:
            blocked = blocked.buffer(inflate_m)
        shapely.prepare(blocked)
        self.workspace = workspace
        self.blocked = blocked
        self.obstacles = [Polygon(o.vertices_m) for o in workspace.obstacles]

    def polygons_free(self, vertices: F64) -> NDArray[np.bool_]:
        """`(N,)` whether each polygon `(N, M, 2)` stays clear of obstacles and walls."""
        polys = shapely.polygons(vertices)
        return np.asarray(~shapely.intersects(self.blocked, polys))

    def footprint_free(self, footprint: Footprint, poses: F64) -> NDArray[np.bool_]:
        """`(N,)` whether the footprint is clear at each pose `(N, 3)`."""
        return self.polygons_free(footprint.at(poses))

    def disks_free(self, centres: F64, radius_m: float) -> NDArray[np.bool_]:
        """`(N,)` whether disks of `radius_m` at `centres` `(N, 2)` are clear."""
        d = shapely.distance(self.blocked, shapely.points(centres))
        return np.asarray(d >= radius_m)

    def clearance(self, centres: F64) -> F64:
        """`(N,)` distance from each point to the nearest obstacle or wall [m] (0 inside one)."""
        return np.asarray(shapely.distance(self.blocked, shapely.points(centres)), dtype=np.float64)


def angle_steps(span_rad: float, radius_m: float, step_m: float) -> int:
    """Number of intermediate angles so that no footprint point moves more than `step_m` between checks."""
    return max(1, math.ceil(abs(span_rad) * radius_m / step_m))


class ClearanceWatch:
    """Per-step obstacle checks of the true bodies of a simulated cell, exact but rarely recomputed.

    A body whose reference point has moved less than its clearance (distance to the nearest obstacle or wall at
    the last full check, minus its own radius) since that check cannot touch anything: the full shapely test
    runs only when a body has used up its room, and then sets a new one. The answers are those of
    `WorkspaceChecker.footprint_free` and `disks_free` at every step (a 1 nm margin keeps shapely's rounding on
    the safe side).
    """

    _MARGIN_M = 1e-9

    def __init__(self, checker: WorkspaceChecker, footprint: Footprint, robot_radius_m: float) -> None:
        """`footprint`: the part's bare outline; `robot_radius_m`: the robots' disk radius."""
        self.checker = checker
        self.footprint = footprint
        self.radius = robot_radius_m
        self._part: tuple[float, float, float] | None = None  # (x, y, room) at the last full check
        self._robots: list[tuple[float, float, float] | None] = []

    @staticmethod
    def _inside(mark: tuple[float, float, float] | None, x: float, y: float) -> bool:
        return mark is not None and math.hypot(x - mark[0], y - mark[1]) < mark[2]

    def check(
        self, part_pose: tuple[float, float, float], centres: list[tuple[float, float]]
    ) -> tuple[bool, list[bool]]:
        """(part clear, each robot clear) at this step."""
        px, py = part_pose[0], part_pose[1]
        part_ok = True
        if not self._inside(self._part, px, py):
            part_ok = bool(self.checker.footprint_free(self.footprint, np.array([part_pose]))[0])
            room = float(self.checker.clearance(np.array([[px, py]]))[0]) - self.footprint.radius_m
            self._part = (px, py, room - self._MARGIN_M) if part_ok else None
        if len(self._robots) != len(centres):
            self._robots = [None] * len(centres)
        stale = [j for j, (x, y) in enumerate(centres) if not self._inside(self._robots[j], x, y)]
        if stale:
            d = self.checker.clearance(np.array([centres[j] for j in stale]))
            for j, dj in zip(stale, d, strict=True):
                ok = bool(dj >= self.radius)
                x, y = centres[j]
                self._robots[j] = (x, y, float(dj) - self.radius - self._MARGIN_M) if ok else None
        return part_ok, [mark is not None for mark in self._robots]


def fits_in_workspace(vertices: F64, bounds_m: tuple[float, float, float, float]) -> tuple[bool, float, float]:
    """Whether the part fits inside the workspace rectangle at some heading (of 360 in a half turn, which repeats
    the extents), and its axis-aligned extent (width, height [m]) at the heading where it fits, or else where
    its extent is smallest (for the message that it does not)."""
    width, height = bounds_m[2] - bounds_m[0], bounds_m[3] - bounds_m[1]
    best = (math.inf, math.inf)
    for k in range(360):
        th = math.pi * k / 360
        c, s = math.cos(th), math.sin(th)
        x = vertices[:, 0] * c - vertices[:, 1] * s
        y = vertices[:, 0] * s + vertices[:, 1] * c
        w, h = float(x.max() - x.min()), float(y.max() - y.min())
        if w <= width and h <= height:
            return True, w, h
        if w * h < best[0] * best[1]:
            best = (w, h)
    return False, *best
