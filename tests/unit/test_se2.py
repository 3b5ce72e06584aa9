"""SE(2) helpers: the one angle wrapping convention and pose composition."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geometry.se2 import compose, relative, transform_points, wrap_angle


@pytest.mark.parametrize(
    ("angle", "wrapped"),
    [(math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi, -math.pi), (0.5, 0.5), (2 * math.pi + 0.25, 0.25)],
)
def test_wrap_angle_maps_into_the_half_open_interval_minus_pi_to_pi(angle: float, wrapped: float) -> None:
    """[−π, π): +π (and its odd multiples) go to −π, as the docstring says."""
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-12)


def test_wrap_angle_stays_in_range_for_many_angles() -> None:
    for a in np.linspace(-50.0, 50.0, 2001):
        w = wrap_angle(float(a))
        assert -math.pi <= w < math.pi
        assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
        assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_relative_inverts_compose() -> None:
    origin = (1.0, -2.0, 0.7)
    rel = (0.3, 0.4, -1.1)
    world = compose(origin, rel)
    np.testing.assert_allclose(relative(origin, world), rel, atol=1e-12)


def test_compose_agrees_with_transform_points() -> None:
    pose = (0.5, 1.5, -2.0)
    pts = np.array([[0.1, 0.2], [-0.3, 0.05]])
    mapped = transform_points(np.array(pose), pts)
    for p, m in zip(pts, mapped, strict=True):
        c = compose(pose, (float(p[0]), float(p[1]), 0.0))
        np.testing.assert_allclose(m, c[:2], atol=1e-12)
