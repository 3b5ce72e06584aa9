"""The contact-mode enumeration against the physics (Eqs. 2–7), the paper's numbers and an independent solver."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from sim_backend.mechanics.compiled_solver import solve_contacts
from sim_backend.mechanics.contact_solver_reference import solve_contacts_reference
from sim_backend.mechanics.contact_types import SLN, SLP, STICK, ContactProblem, ContactSolution, ContactSolutions
from tests.contact_samples import primitive_problem, random_problems, stack_problems
from tests.oracle.fb_solver import OracleProblem, support_wrench
from tests.oracle.fb_solver import solve as oracle_solve

# Residual tolerance of the issue: every returned solution satisfies Eqs. 2–7 to 1e-8 (N and m/s).
RESIDUAL_TOL = 1e-8


def residuals(p: ContactProblem, b: int, s: ContactSolution) -> dict[str, float]:
    """Largest violation of each condition of Eqs. 3–7 for solution `s` of problem `b` (0 when satisfied)."""
    xi = np.array(s.twist)
    ln = np.array(s.lambda_n)
    lt = np.array(s.lambda_t)
    N, T = p.normal_rows[b], p.tangent_rows[b]
    mu = float(p.mu_c[b])
    wf = support_wrench(xi, p.support_offsets[b], p.support_friction[b], p.smoothing, float(p.length_scale_m[b]))
    vn = N @ xi - p.normal_rhs[b]
    vt = T @ xi - p.tangent_rhs[b]
    active = p.active[b]
    sliding = np.abs(vt) > RESIDUAL_TOL
    return {
        "equilibrium": float(np.max(np.abs(N.T @ ln + T.T @ lt + wf))),
        "separation": float(np.max(np.where(active, -vn, 0.0), initial=0.0)),
        "normal_force": float(np.max(-ln, initial=0.0)),
        "normal_complementarity": float(np.max(np.abs(vn * ln))),
        "cone": float(np.max(np.abs(lt) - mu * ln, initial=0.0)),
        "sliding_friction": float(np.max(np.where(sliding, np.abs(lt + np.sign(vt) * mu * ln), 0.0))),
        "inactive_force": float(np.max(np.where(active, 0.0, np.abs(ln) + np.abs(lt)))),
    }


def test_nominal_translations_match_the_decoded_table(scenario: Scenario, part: PartGeometry) -> None:
    """docs/physics.md §1.3: nominal twists and normal forces of the four translation rows."""
    expected = {
        # name: (twist, λ_n of robots 1/2 or their family ranges)
        "x+": ((0.1, 0.0, 0.0), ((0.705, 0.705), (1.257, 1.257))),
        "y+": ((0.0, 0.1, 0.0), ((1.676, 1.676), (0.286, 0.286))),
        "x-": ((-0.1, 0.0, 0.0), ((0.49, 1.10), (0.87, 1.48))),
        "y-": ((0.0, -0.1, 0.0), ((0.64, 1.37), (0.59, 1.32))),
    }
    for name, (twist, ranges) in expected.items():
        sol = solve_contacts_reference(primitive_problem(scenario, part, name)).solutions(0)
        assert len(sol) == 1, name
        (s,) = sol
        assert s.modes == (STICK, STICK), name
        # The table rounds to 3 decimals (2 for the families).
        np.testing.assert_allclose(s.twist, twist, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(np.array(s.lambda_n_range), np.array(ranges), atol=6e-3, err_msg=name)


def test_nominal_rotation_spins_at_the_anchor_rate(scenario: Scenario, part: PartGeometry) -> None:
    """docs/physics.md §7: nominal +θ has ω(0) = 0.1912 rad/s, COM velocity (−0.0004, −0.0215) m/s, slide/slide."""
    (s,) = solve_contacts_reference(primitive_problem(scenario, part, "theta+")).solutions(0)
    assert s.modes == (SLN, SLN)
    assert s.twist[2] == pytest.approx(0.1912, abs=5e-5)
    np.testing.assert_allclose(s.twist[:2], (-0.0004, -0.0215), atol=5e-5)
    np.testing.assert_allclose(s.lambda_n, (6.32, 6.06), atol=5e-3)
    (m,) = solve_contacts_reference(primitive_problem(scenario, part, "theta-")).solutions(0)
    assert m.modes == (SLP, SLP)
    # −θ is the mirror image of +θ about y = x: ω flips, v swaps components.
    assert m.twist[2] == pytest.approx(-s.twist[2], abs=1e-9)
    np.testing.assert_allclose(m.twist[:2], s.twist[1::-1], atol=1e-9)


def test_part_floor_friction_scales_forces_and_leaves_motion_unchanged(scenario: Scenario, part: PartGeometry) -> None:
    """docs/physics.md §2.1: the system is homogeneous in (λ, μ_s)."""
    base = random_problems(scenario, part, 12, seed=7, velocity_error_m_s=0.01)
    for p in base:
        scaled = dataclasses.replace(p, support_friction=2.5 * p.support_friction)
        a = solve_contacts_reference(p).solutions(0)
        b = solve_contacts_reference(scaled).solutions(0)
        assert len(a) == len(b)
        for sa, sb in zip(a, b, strict=True):
            assert sa.modes == sb.modes
            # Twists agree to the root-finder's precision; forces scale exactly with μ_s.
            np.testing.assert_allclose(sb.twist, sa.twist, atol=1e-10)
            np.testing.assert_allclose(sb.lambda_n, 2.5 * np.array(sa.lambda_n), rtol=1e-7, atol=1e-9)


def test_robot_speed_scales_the_twist_and_not_the_forces(scenario: Scenario, part: PartGeometry) -> None:
    """Without the gap term ξ is 1-homogeneous in the robot velocities (the regularised friction keeps it exact)."""
    for p in random_problems(scenario, part, 12, seed=8, velocity_error_m_s=0.01):
        fast = dataclasses.replace(p, normal_rhs=3.0 * p.normal_rhs, tangent_rhs=3.0 * p.tangent_rhs)
        a = solve_contacts_reference(p).solutions(0)
        b = solve_contacts_reference(fast).solutions(0)
        assert len(a) == len(b)
        for sa, sb in zip(a, b, strict=True):
            np.testing.assert_allclose(sb.twist, 3.0 * np.array(sa.twist), rtol=1e-7, atol=1e-11)
            np.testing.assert_allclose(sb.lambda_n, sa.lambda_n, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("solve", [solve_contacts_reference, solve_contacts], ids=["numpy", "compiled"])
@pytest.mark.parametrize("seed", [11, 12])
def test_every_solution_satisfies_the_complementarity_system(
    scenario: Scenario, part: PartGeometry, seed: int, solve: Callable[[ContactProblem], ContactSolutions]
) -> None:
    """Property: on random configurations every solution of either solver satisfies Eqs. 3–7 to 1e-8."""
    problems = random_problems(scenario, part, 60, seed=seed, velocity_error_m_s=0.05)
    batch = stack_problems(problems)
    sols = solve(batch)
    checked = 0
    for b in range(batch.batch):
        for s in sols.solutions(b):
            worst = residuals(batch, b, s)
            assert max(worst.values()) <= RESIDUAL_TOL, (b, s.modes, worst)
            checked += 1
    assert checked >= 60  # every configuration here has at least one solution


@pytest.mark.slow
def test_an_independent_multistart_solver_finds_no_missed_solution(scenario: Scenario, part: PartGeometry) -> None:
    """Every solution the Fischer–Burmeister oracle converges to is one the enumerator reports (the compiled
    solver the product runs, and the numpy reference)."""
    problems = random_problems(scenario, part, 24, seed=21, velocity_error_m_s=0.05)
    missed = []
    found = 0
    for i, p in enumerate(problems):
        mine = [np.array(s.twist) for s in solve_contacts(p).solutions(0)]
        reference = [np.array(s.twist) for s in solve_contacts_reference(p).solutions(0)]
        assert len(mine) == len(reference)
        assert all(np.array_equal(a, b) for a, b in zip(mine, reference, strict=True))
        scale = np.array([1.0, 1.0, float(p.length_scale_m[0])])
        oracle = oracle_solve(
            OracleProblem.from_arrays(p, 0),
            starts=40,
            seed=i,
        )
        found += len(oracle)
        for o in oracle:
            # The oracle converges to 1e-10 in scaled residual; its twists agree with ours to ~1e-9 m/s.
            if not any(np.sum(np.abs((o.twist - m) * scale)) < 1e-6 for m in mine):
                missed.append((i, o.twist.tolist(), [m.tolist() for m in mine]))
    assert found > 24  # the oracle did converge (most problems, several starts each)
    assert not missed


def test_batched_solve_equals_one_problem_at_a_time(scenario: Scenario, part: PartGeometry) -> None:
    """A batch must not mix its problems: the same solutions as solving each alone."""
    problems = random_problems(scenario, part, 40, seed=31, velocity_error_m_s=0.03)
    together = solve_contacts_reference(stack_problems(problems))
    for b, p in enumerate(problems):
        alone = solve_contacts_reference(p)
        assert np.array_equal(alone.distinct[0], together.distinct[b])
        np.testing.assert_allclose(
            together.twist[b][together.distinct[b]], alone.twist[0][alone.distinct[0]], rtol=0, atol=1e-12
        )


def test_warm_start_changes_iterations_not_results(scenario: Scenario, part: PartGeometry) -> None:
    """`warm_start` only speeds the single-contact minimisation up."""
    batch = stack_problems(random_problems(scenario, part, 30, seed=41, velocity_error_m_s=0.05))
    cold = solve_contacts_reference(batch)
    other = stack_problems(random_problems(scenario, part, 30, seed=42, velocity_error_m_s=0.05))
    warm = solve_contacts_reference(batch, warm_start=solve_contacts_reference(other).plane_twists)
    assert np.array_equal(cold.distinct, warm.distinct)
    np.testing.assert_allclose(
        np.where(cold.distinct[..., None], cold.twist, 0.0),
        np.where(warm.distinct[..., None], warm.twist, 0.0),
        atol=1e-11,
    )


def test_robots_moving_away_leave_the_part_at_rest(scenario: Scenario, part: PartGeometry) -> None:
    """Both contacts open: the only solution is ξ = 0 with no force."""
    p = primitive_problem(scenario, part, "x+")
    away = dataclasses.replace(p, normal_rhs=-np.abs(p.normal_rhs), tangent_rhs=0.0 * p.tangent_rhs)
    (s,) = solve_contacts_reference(away).solutions(0)
    assert s.twist == (0.0, 0.0, 0.0)
    assert s.lambda_n == (0.0, 0.0)


def test_a_lone_pusher_drives_the_part_through_one_contact(scenario: Scenario, part: PartGeometry) -> None:
    """With robot 2 inactive, every solution has contact 2 separated and satisfies the equations."""
    p = primitive_problem(scenario, part, "y+")
    lone = dataclasses.replace(p, active=np.array([[True, False]]))
    sols = solve_contacts_reference(lone).solutions(0)
    assert sols
    for s in sols:
        assert s.lambda_n[1] == 0.0
        assert s.lambda_n[0] > 0.0
        assert max(residuals(lone, 0, s).values()) <= RESIDUAL_TOL
