"""Time stepping: exact constant-twist motion and the rotation primitive's kinematic anchors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.primitives import scenario_primitive
from planner.robustness import rollout_nominal
from sim_backend.mechanics.stepper import advance_pose, body_displacement


def test_advance_pose_is_exact_for_a_constant_twist() -> None:
    """Against a fine explicit integration of ċ = R(ωt) v, θ̇ = ω."""
    pose = np.array([[0.3, -0.2, 0.4]])
    twist = np.array([[0.08, -0.03, 0.6]])
    exact = advance_pose(pose, twist, 0.7)
    n = 200_000
    t = (np.arange(n) + 0.5) * (0.7 / n)
    c, s = np.cos(0.6 * t), np.sin(0.6 * t)
    v = np.stack((c * 0.08 - s * -0.03, s * 0.08 + c * -0.03), axis=-1)
    ref = pose[0, :2] + v.sum(axis=0) * (0.7 / n)
    # Midpoint rule error O(h²) ≈ 1e-12 m here.
    np.testing.assert_allclose(exact[0, :2], ref, atol=1e-10)
    assert exact[0, 2] == pytest.approx(0.4 + 0.42, abs=1e-15)
    # ω = 0 is a plain translation.
    np.testing.assert_allclose(advance_pose(pose, np.array([[0.1, 0.2, 0.0]]), 2.0)[0], (0.5, 0.2, 0.4), atol=1e-15)


def test_body_displacement_inverts_a_pose_composition() -> None:
    start = np.array([[1.0, 2.0, 0.5]])
    c, s = math.cos(0.5), math.sin(0.5)
    end = np.array([[1.0 + c * 0.3 - s * 0.1, 2.0 + s * 0.3 + c * 0.1, 0.7]])
    np.testing.assert_allclose(body_displacement(start, end)[0], (0.3, 0.1, 0.2), atol=1e-12)


@pytest.mark.parametrize(("distance", "theta_deg"), [(0.3, 28.0), (0.4, 33.5), (0.5, 37.2)])
def test_rotation_primitive_hits_the_kinematic_anchors(scenario: Scenario, distance: float, theta_deg: float) -> None:
    """docs/physics.md §7: nominal +θ reaches 28.0°, 33.5°, 37.2° at d = 0.3, 0.4, 0.5 m (rounded to 0.1°)."""
    result = rollout_nominal(scenario, "theta+", distance)
    assert math.degrees(result.final[2]) == pytest.approx(theta_deg, abs=0.06)
    assert result.solutions_max >= 1


def test_rotation_follows_the_two_disk_kinematics(scenario: Scenario, part: PartGeometry) -> None:
    """docs/physics.md §2.4: with contacts on parallel edges, θ = ψ − acos(W/|D|) for D = C1 − C2, W = W_c + 2r."""
    _, prim = scenario_primitive(scenario, "theta+")
    for d in (0.1, 0.25, 0.45):
        result = rollout_nominal(scenario, "theta+", d)
        centres = prim.start_centres + d * prim.headings
        D = centres[0] - centres[1]
        W = 1.0 + 2 * scenario.robot.radius_m
        psi = math.atan2(-D[0], D[1])
        theta = psi - math.acos(W / math.hypot(*D))
        # First-order time stepping at h = 0.05 s: ~0.03° from the h → 0 limit (docs/physics.md §2.4).
        assert math.degrees(result.final[2]) == pytest.approx(math.degrees(theta), abs=0.05)


def test_nominal_translation_moves_the_part_by_the_robot_travel(scenario: Scenario) -> None:
    result = rollout_nominal(scenario, "y-", 0.8)
    np.testing.assert_allclose(result.final, (0.0, -0.8, 0.0), atol=1e-9)
    assert result.solutions_max == 1
    assert result.phi_failure is None
