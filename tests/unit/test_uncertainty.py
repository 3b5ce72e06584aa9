"""The uncertainty sampler: inside its sets, on their boundary as often as asked, reproducible."""

from __future__ import annotations

import numpy as np

from geometry.part import PartGeometry
from geometry.polygon import contains_point
from messages.scenario import Scenario
from planner.uncertainty import draw_uncertainty, primitive_rng
from sim_backend.mechanics.support_friction import support_loads
from sim_backend.mechanics.supports import vertex_support_sets


def test_draws_stay_inside_the_uncertainty_set(scenario: Scenario, part: PartGeometry) -> None:
    er, fr = scenario.errors, scenario.friction
    u = draw_uncertainty(scenario, part, 400, 10.0, np.random.default_rng(1))
    assert np.all(np.hypot(u.offsets[:, 0], u.offsets[:, 1]) <= er.E_t_m + 1e-15)
    assert np.all(np.abs(u.offsets[:, 2]) <= er.E_theta_rad + 1e-15)
    assert np.all((u.mu_c >= fr.mu_c_range[0]) & (u.mu_c <= fr.mu_c_range[1]))
    assert np.all(np.hypot(u.velocity.vectors[..., 0], u.velocity.vectors[..., 1]) <= er.E_v_m_s + 1e-15)
    w = support_loads(u.supports_body, 1.0)
    assert np.all(w >= scenario.supports.min_barycentric - 1e-12)
    random = u.supports_body[~u.vertex_set].reshape(-1, 2)
    assert all(contains_point(part.vertices, p) for p in random)
    # Segments cover the whole push.
    assert np.all(u.velocity.switch_s[..., -1] > 10.0) or u.velocity.switch_s.shape[-1] > 20


def test_boundary_fraction_puts_draws_on_the_boundary(scenario: Scenario, part: PartGeometry) -> None:
    u = draw_uncertainty(scenario, part, 4000, 1.0, np.random.default_rng(2))
    on_edge = np.isclose(np.abs(u.offsets[:, 2]), scenario.errors.E_theta_rad)
    # Binomial(4000, 0.5): 5 σ is ±0.04.
    assert abs(on_edge.mean() - scenario.sampling.boundary_fraction) < 0.04


def test_vertex_support_sets_come_first_and_hold_the_com(scenario: Scenario, part: PartGeometry) -> None:
    sets = vertex_support_sets(part, scenario.supports.min_barycentric)
    assert len(sets) > 0
    u = draw_uncertainty(scenario, part, 50, 1.0, np.random.default_rng(3))
    np.testing.assert_array_equal(u.supports_body[: len(sets)], sets)
    assert u.vertex_set[: len(sets)].all()
    assert not u.vertex_set[len(sets) :].any()


def test_a_seed_and_name_fix_every_draw(scenario: Scenario, part: PartGeometry) -> None:
    a = draw_uncertainty(scenario, part, 30, 5.0, primitive_rng(7, "x+"))
    b = draw_uncertainty(scenario, part, 30, 5.0, primitive_rng(7, "x+"))
    c = draw_uncertainty(scenario, part, 30, 5.0, primitive_rng(7, "y+"))
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.velocity.vectors, b.velocity.vectors)
    assert not np.array_equal(a.offsets, c.offsets)
