"""Support loads (Eq. 2) and the regularised support friction wrench."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.mechanics.support_friction import (
    SupportError,
    dissipation,
    friction_wrench,
    support_loads,
    support_loads_checked,
)

SUPPORTS = np.array([[-0.3375, 0.5625], [0.5625, -0.3375], [-0.3375, -0.3375]])  # PHYSICS nominal, from the COM


def test_support_loads_balance_weight_and_moments() -> None:
    w = support_loads_checked(SUPPORTS, 24.525)
    assert np.sum(w) == pytest.approx(24.525, rel=1e-14)
    np.testing.assert_allclose(w @ SUPPORTS, 0.0, atol=1e-12)
    assert np.all(w > 0)


def test_support_loads_reject_tipping_and_collinear_supports() -> None:
    with pytest.raises(SupportError, match="outside the support triangle"):
        support_loads_checked(SUPPORTS + np.array([1.0, 0.0]), 10.0)
    with pytest.raises(SupportError, match="collinear"):
        support_loads_checked(np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0]]), 10.0)
    assert np.all(np.isnan(support_loads(np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0]]), 10.0)))


def test_friction_wrench_is_minus_the_gradient_of_dissipation() -> None:
    rng = np.random.default_rng(3)
    fw = np.array([0.7, 0.8, 0.5])
    for _ in range(20):
        xi = rng.normal(0.0, 0.1, 3)
        g = np.zeros(3)
        h = 1e-7
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            g[k] = (dissipation(xi + e, SUPPORTS, fw, 1e-6, 0.72) - dissipation(xi - e, SUPPORTS, fw, 1e-6, 0.72)) / (
                2 * h
            )
        # Central differences of a smooth function: error O(h²) relative to |∇D| ~ 1 N.
        np.testing.assert_allclose(friction_wrench(xi, SUPPORTS, fw, 1e-6, 0.72), -g, atol=1e-6)


def test_dissipation_is_exactly_one_homogeneous() -> None:
    """The relative regulariser keeps D(tξ) = t D(ξ), so every mode solution scales with the robot speed."""
    xi = np.array([0.03, -0.02, 0.4])
    fw = np.array([0.7, 0.8, 0.5])
    for t in (1e-3, 0.5, 7.0):
        assert dissipation(t * xi, SUPPORTS, fw, 1e-6, 0.72) == pytest.approx(
            t * dissipation(xi, SUPPORTS, fw, 1e-6, 0.72), rel=1e-13
        )
        np.testing.assert_allclose(
            friction_wrench(t * xi, SUPPORTS, fw, 1e-6, 0.72),
            friction_wrench(xi, SUPPORTS, fw, 1e-6, 0.72),
            rtol=1e-12,
        )


def test_pure_translation_friction_acts_at_the_com() -> None:
    """docs/physics.md §7: for pure translation the resultant is −μ_s m g v̂ with no moment (Σ w_i s_i = 0)."""
    w = support_loads_checked(SUPPORTS, 24.525)
    wf = friction_wrench(np.array([0.1, 0.0, 0.0]), SUPPORTS, 0.08 * w, 1e-6, 0.72)
    np.testing.assert_allclose(wf, (-0.08 * 24.525, 0.0, 0.0), atol=1e-9)
