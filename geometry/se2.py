"""Planar rigid motions: poses, angle wrapping, body-to-world maps.

A pose is `(x, y, theta)` [m, m, rad] of a body frame in the world frame; `theta` is counter-clockwise from
the world x axis.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np

from geometry.linalg import F64, rot2

Pose = tuple[float, float, float]
"""(x, y, theta) [m, m, rad; world frame]."""


def wrap_angle(a: float) -> float:
    """`a` wrapped to [−π, π) [rad]: +π maps to −π (the one wrapping convention of Tandem)."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def rotate(theta: float, x: float, y: float) -> tuple[float, float]:
    """The vector (x, y) turned by `theta` [rad] counter-clockwise: R(θ)·(x, y)."""
    c, s = math.cos(theta), math.sin(theta)
    return c * x - s * y, s * x + c * y


def to_world(pose: Pose, x: float, y: float) -> tuple[float, float]:
    """The body-frame point (x, y) of a body at `pose`, in the world [m]."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[0] + c * x - s * y, pose[1] + s * x + c * y


def compose(pose: Pose, rel: Pose) -> Pose:
    """The pose `rel`, given in the frame of `pose`, expressed in the world (θ not wrapped)."""
    x, y = to_world(pose, rel[0], rel[1])
    return x, y, pose[2] + rel[2]


def relative(origin: Pose, pose: Pose) -> Pose:
    """`pose` expressed in the frame of `origin` (θ not wrapped); the inverse of `compose`."""
    c, s = math.cos(origin[2]), math.sin(origin[2])
    dx, dy = pose[0] - origin[0], pose[1] - origin[1]
    return c * dx + s * dy, -s * dx + c * dy, pose[2] - origin[2]


def mean_pose(poses: F64) -> Pose:
    """The mean of `(N, 3)` poses: positions averaged, headings by their circular mean (wrapped)."""
    theta = math.atan2(float(np.mean(np.sin(poses[:, 2]))), float(np.mean(np.cos(poses[:, 2]))))
    return float(np.mean(poses[:, 0])), float(np.mean(poses[:, 1])), theta


def transform_points(pose: F64, points: F64) -> F64:
    """Map body-frame points into the world.

    Args:
        pose: `(..., 3)` poses (x, y, theta).
        points: `(..., n, 2)` body-frame points (broadcast against `pose`).

    Returns:
        `(..., n, 2)` world-frame points.
    """
    R = rot2(pose[..., 2])
    return cast(F64, np.einsum("...ij,...nj->...ni", R, points) + pose[..., None, :2])
