"""The compiled single-problem solver returns the numpy solver's solution sets, to the last bit where it can."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.contact_samples import random_problems, stack_problems
from sim_backend.mechanics.compiled_solver import solve_contacts_compiled
from sim_backend.mechanics.contact_solver import (
    DEFAULT_SETTINGS,
    ContactProblem,
    ContactSolutions,
    SolverSettings,
    solve_contacts,
)
from tandem.commands.contact import build_contact_problem, read_contact_input
from tests.unit.test_contact_solver import RESIDUAL_TOL, residuals

DATA = Path(__file__).resolve().parents[1] / "data"
# The bound on any difference from the numpy solver; measured: 0 (bit-identical) on every case here.
RTOL = 1e-12
_FIELDS = ("twist", "lambda_n", "lambda_t", "lambda_n_min", "lambda_n_max", "force_max", "plane_twists")


def _max_rel_difference(a: ContactSolutions, c: ContactSolutions) -> float:
    """Same slots, modes and flags; returns the largest relative difference of the numeric fields."""
    assert np.array_equal(a.modes, c.modes)
    assert np.array_equal(a.valid, c.valid)
    assert np.array_equal(a.distinct, c.distinct)
    assert np.array_equal(a.truncated, c.truncated)
    worst = 0.0
    for name in _FIELDS:
        x, y = getattr(a, name), getattr(c, name)
        fin = np.isfinite(x)
        assert np.array_equal(fin, np.isfinite(y)), name
        assert np.array_equal(x[~fin], y[~fin], equal_nan=True), name
        np.testing.assert_allclose(y[fin], x[fin], rtol=RTOL, atol=0.0, err_msg=name)
        diff = np.abs(y[fin] - x[fin])
        scale = np.maximum(np.abs(x[fin]), np.abs(y[fin]))
        rel = np.where(diff > 0.0, diff / np.where(scale > 0.0, scale, 1.0), 0.0)
        worst = max(worst, float(np.max(rel, initial=0.0)))
    return worst


def _regression_problems(scenario: Scenario) -> list[tuple[str, ContactProblem]]:
    out = []
    for path in sorted(DATA.glob("*.json")):
        problem, _ = build_contact_problem(read_contact_input(path, scenario.mechanics))
        out.append((path.name, problem))
    return out


@pytest.mark.parametrize("seed", [101, 102, 103])
def test_random_problems_match_the_numpy_solver_one_at_a_time(
    scenario: Scenario, part: PartGeometry, seed: int
) -> None:
    """Translation and rotation rows with velocity errors: each problem alone, numpy against compiled."""
    problems = random_problems(scenario, part, 120, seed=seed, velocity_error_m_s=0.05)
    names = {p.name for p in scenario.primitives}
    assert any(n.startswith("theta") for n in names)
    assert any(not n.startswith("theta") for n in names)
    worst = 0.0
    for p in problems:
        worst = max(worst, _max_rel_difference(solve_contacts(p), solve_contacts_compiled(p)))
    assert worst <= RTOL


def test_a_batch_matches_the_numpy_batch(scenario: Scenario, part: PartGeometry) -> None:
    """The batched numpy path (chunked) against the compiled loop over the same batch."""
    batch = stack_problems(random_problems(scenario, part, 300, seed=104, velocity_error_m_s=0.02))
    assert _max_rel_difference(solve_contacts(batch), solve_contacts_compiled(batch)) <= RTOL


def test_regression_states_match(scenario: Scenario) -> None:
    """tests/data/*.json (the states `tandem contact` reads): the same solutions and flags."""
    cases = _regression_problems(scenario)
    assert len(cases) >= 3
    for name, p in cases:
        a, c = solve_contacts(p), solve_contacts_compiled(p)
        assert _max_rel_difference(a, c) <= RTOL, name
        assert len(c.solutions(0)) == len(a.solutions(0)) >= 1, name


def test_three_solutions_state_keeps_its_three_solutions(scenario: Scenario) -> None:
    """The multiple-solution state: compiled mode pairs equal the numpy ones, solution by solution."""
    problem, _ = build_contact_problem(read_contact_input(DATA / "theta_plus_three_solutions.json", scenario.mechanics))
    a, c = solve_contacts(problem).solutions(0), solve_contacts_compiled(problem).solutions(0)
    assert len(a) == len(c) == 3
    for sa, sc in zip(a, c, strict=True):
        assert sa.modes == sc.modes
        np.testing.assert_allclose(sc.twist, sa.twist, rtol=RTOL, atol=0.0)


def test_truncation_and_other_settings_match(scenario: Scenario, part: PartGeometry) -> None:
    """Few root slots (so `truncated` is set) and a coarser scan: the flags and slots still agree."""
    settings = dataclasses.replace(DEFAULT_SETTINGS, max_roots_per_mode=1, scan_points_per_support=8)
    problems = random_problems(scenario, part, 120, seed=105, velocity_error_m_s=0.05)
    batch = stack_problems(problems)
    assert _max_rel_difference(solve_contacts(batch, settings), solve_contacts_compiled(batch, settings)) <= RTOL
    wide = SolverSettings(max_roots_per_mode=6, scan_points_per_support=48)
    assert _max_rel_difference(solve_contacts(batch, wide), solve_contacts_compiled(batch, wide)) <= RTOL


def test_warm_start_matches(scenario: Scenario, part: PartGeometry) -> None:
    """With the previous solve's plane minimisers as warm start, the same results as numpy's warm start."""
    batch = stack_problems(random_problems(scenario, part, 60, seed=106, velocity_error_m_s=0.05))
    other = stack_problems(random_problems(scenario, part, 60, seed=107, velocity_error_m_s=0.05))
    warm = solve_contacts(other).plane_twists
    a = solve_contacts(batch, warm_start=warm)
    c = solve_contacts_compiled(batch, warm_start=warm)
    assert _max_rel_difference(a, c) <= RTOL


def test_every_compiled_solution_of_the_regression_states_satisfies_the_complementarity_system(
    scenario: Scenario,
) -> None:
    """The random-problem property runs on both solvers in test_contact_solver.py; here the tests/data states."""
    for _, p in _regression_problems(scenario):
        for s in solve_contacts_compiled(p).solutions(0):
            assert max(residuals(p, 0, s).values()) <= RESIDUAL_TOL
