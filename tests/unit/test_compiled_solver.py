"""The compiled single-problem solver returns the numpy solver's solution sets, to the last bit where it can."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from geometry.linalg import F64
from geometry.part import PartGeometry
from messages.scenario import Scenario
from sim_backend.mechanics.compiled_solver import closest_solution, solve_contacts
from sim_backend.mechanics.contact_solver_reference import solve_contacts_reference
from sim_backend.mechanics.contact_types import (
    DEFAULT_SETTINGS,
    ContactMode,
    ContactProblem,
    ContactSolutions,
    ModeGroup,
    SolverSettings,
)
from tandem.config.contact_input import build_contact_problem, read_contact_input
from tests.contact_samples import random_problems, stack_problems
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
        worst = max(worst, _max_rel_difference(solve_contacts_reference(p), solve_contacts(p)))
    assert worst <= RTOL


def test_a_batch_matches_the_numpy_batch(scenario: Scenario, part: PartGeometry) -> None:
    """The batched numpy path (chunked) against the compiled loop over the same batch."""
    batch = stack_problems(random_problems(scenario, part, 300, seed=104, velocity_error_m_s=0.02))
    assert _max_rel_difference(solve_contacts_reference(batch), solve_contacts(batch)) <= RTOL


def test_regression_states_match(scenario: Scenario) -> None:
    """tests/data/*.json (the states `tandem contact` reads): the same solutions and flags."""
    cases = _regression_problems(scenario)
    assert len(cases) >= 3
    for name, p in cases:
        a, c = solve_contacts_reference(p), solve_contacts(p)
        assert _max_rel_difference(a, c) <= RTOL, name
        assert len(c.solutions(0)) == len(a.solutions(0)) >= 1, name


def test_three_solutions_state_keeps_its_three_solutions(scenario: Scenario) -> None:
    """The multiple-solution state: compiled mode pairs equal the numpy ones, solution by solution."""
    problem, _ = build_contact_problem(read_contact_input(DATA / "theta_plus_three_solutions.json", scenario.mechanics))
    a, c = solve_contacts_reference(problem).solutions(0), solve_contacts(problem).solutions(0)
    assert len(a) == len(c) == 3
    for sa, sc in zip(a, c, strict=True):
        assert sa.modes == sc.modes
        np.testing.assert_allclose(sc.twist, sa.twist, rtol=RTOL, atol=0.0)


def test_truncation_and_other_settings_match(scenario: Scenario, part: PartGeometry) -> None:
    """Few root slots (so `truncated` is set) and a coarser scan: the flags and slots still agree."""
    settings = dataclasses.replace(DEFAULT_SETTINGS, max_roots_per_mode=1, scan_points_per_support=8)
    problems = random_problems(scenario, part, 120, seed=105, velocity_error_m_s=0.05)
    batch = stack_problems(problems)
    assert _max_rel_difference(solve_contacts_reference(batch, settings), solve_contacts(batch, settings)) <= RTOL
    wide = SolverSettings(max_roots_per_mode=6, scan_points_per_support=48)
    assert _max_rel_difference(solve_contacts_reference(batch, wide), solve_contacts(batch, wide)) <= RTOL


def test_warm_start_matches(scenario: Scenario, part: PartGeometry) -> None:
    """With the previous solve's plane minimisers as warm start, the same results as numpy's warm start."""
    batch = stack_problems(random_problems(scenario, part, 60, seed=106, velocity_error_m_s=0.05))
    other = stack_problems(random_problems(scenario, part, 60, seed=107, velocity_error_m_s=0.05))
    warm = solve_contacts_reference(other).plane_twists
    a = solve_contacts_reference(batch, warm_start=warm)
    c = solve_contacts(batch, warm_start=warm)
    assert _max_rel_difference(a, c) <= RTOL


def test_every_compiled_solution_of_the_regression_states_satisfies_the_complementarity_system(
    scenario: Scenario,
) -> None:
    """The random-problem property runs on both solvers in test_contact_solver.py; here the tests/data states."""
    for _, p in _regression_problems(scenario):
        for s in solve_contacts(p).solutions(0):
            assert max(residuals(p, 0, s).values()) <= RESIDUAL_TOL


def _compact(c: ContactSolutions, a: ContactSolutions) -> ContactSolutions:
    """The compiled full-layout result restricted to the slots whose mode pairs numpy's subset solve returned."""
    full = [tuple(m) for m in c.modes]
    # Slots of a mode pair repeat (root slots): take the numpy layout's pairs in order, each at its next slot.
    taken: list[int] = []
    for m in a.modes:
        start = taken[-1] + 1 if taken else 0
        taken.append(full.index(tuple(m), start))
    idx = np.array(taken)
    fields = {name: getattr(c, name) for name in c.__dict__}
    for name in ("valid", "distinct", "twist", "lambda_n", "lambda_t", "lambda_n_min", "lambda_n_max", "force_max"):
        fields[name] = fields[name][:, idx]
    fields["modes"] = c.modes[idx]
    return ContactSolutions(**fields)


@pytest.mark.parametrize(
    "groups",
    [
        frozenset({ModeGroup.STICK_STICK, ModeGroup.STICK_SLIDE}),
        frozenset({ModeGroup.TWO_ROWS}),
        frozenset({ModeGroup.ONE_SLIDE}),
        frozenset({ModeGroup.FREE}),
    ],
    ids=["closed-form", "two-rows", "one-slide", "free"],
)
def test_a_subset_of_mode_groups_matches_the_numpy_subset_solve(
    scenario: Scenario, part: PartGeometry, groups: frozenset[ModeGroup]
) -> None:
    """A simulated world solves one group at a time: same solutions, merging among that group only, same flags.

    Other groups' slots are never valid, and the plane minimisers are the warm start handed back when the
    single-slide group is not solved.
    """
    batch = stack_problems(random_problems(scenario, part, 150, seed=108, velocity_error_m_s=0.05))
    warm = solve_contacts_reference(
        stack_problems(random_problems(scenario, part, 150, seed=109, velocity_error_m_s=0.05))
    ).plane_twists
    for w in (None, warm):
        a = solve_contacts_reference(batch, warm_start=w, groups=groups)
        c = solve_contacts(batch, warm_start=w, groups=groups)
        assert int(np.sum(c.valid)) == int(np.sum(a.valid)) > 0 or groups == frozenset({ModeGroup.FREE})
        assert _max_rel_difference(a, _compact(c, a)) <= RTOL


def test_a_closed_loop_world_steps_bit_identically_with_either_solver(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lockstep world (persistent mode groups, B = 1) under the reference solver and the compiled one.

    Every step's solve inputs, propagated twist and mode pair are identical: a closed loop amplifies any
    difference into different trajectories within seconds.
    """
    import sim_backend.world as world_module
    from sim_backend.mechanics import stepper
    from tandem.lockstep.simulation import run_trial

    def reference(p: ContactProblem, s: SolverSettings, w: F64 | None, g: frozenset[ModeGroup]) -> ContactSolutions:
        return solve_contacts_reference(p, s, w, g)

    runs = []
    for solve in (reference, stepper.COMPILED.solve):
        steps: list[tuple[F64, F64, object]] = []

        def recorded(
            *args: Any, solve: stepper.SolveFn = solve, steps: list[tuple[F64, F64, object]] = steps, **kw: Any
        ) -> stepper.ContactState:
            state = stepper.solve_state_persistent(*args, **{**kw, "solve": solve})
            steps.append((args[1].copy(), state.twist.copy(), state.modes))
            return state

        monkeypatch.setattr(world_module, "solve_state_persistent", recorded)
        result = run_trial(scenario, "theta+", 0.3, seed=5, trial=2, box=None)
        runs.append((steps, result.final))
    (a, fa), (c, fc) = runs
    assert len(a) == len(c) > 100
    assert sum(1 for s in a if s[2] is not None and s[2] != (ContactMode.SEP, ContactMode.SEP)) > 50
    for i, (x, y) in enumerate(zip(a, c, strict=True)):
        assert np.array_equal(x[0], y[0]), f"step {i}: robot centres"
        assert np.array_equal(x[1], y[1]), f"step {i}: twist"
        assert x[2] == y[2], f"step {i}: modes"
    assert fa == fc


def test_the_closest_solution_is_numpys_argmin_with_ties_and_nans() -> None:
    """The continuity choice of the stepper: scaled-L1 argmin over distinct slots, first on ties, NaN first."""
    rng = np.random.default_rng(110)
    B, C, L = 400, 46, 0.31
    twist = rng.normal(size=(B, C, 3))
    twist[:, 10] = twist[:, 3]  # exact ties: the lower slot wins
    twist[rng.random((B, C)) < 0.01, 2] = np.nan
    distinct = rng.random((B, C)) < 0.2
    distinct[:20] = False  # problems without a solution
    previous = rng.normal(size=(B, 3))
    previous[5] = twist[5, 3]  # a zero cost
    cost = np.sum(np.abs((twist - previous[:, None, :]) * np.array([1.0, 1.0, L])), axis=-1)
    cost = np.where(distinct, cost, np.inf)
    has = np.any(distinct, axis=-1)
    want_slot = np.where(has, np.argmin(cost, axis=-1), -1)
    want = np.where(has[:, None], np.take_along_axis(twist, np.argmin(cost, axis=-1)[:, None, None], 1)[:, 0], 0.0)
    sol = ContactSolutions(
        valid=distinct,
        distinct=distinct,
        twist=twist,
        lambda_n=np.zeros((B, C, 2)),
        lambda_t=np.zeros((B, C, 2)),
        lambda_n_min=np.zeros((B, C, 2)),
        lambda_n_max=np.zeros((B, C, 2)),
        force_max=np.zeros((B, C, 2)),
        modes=np.zeros((C, 2), dtype=np.int8),
        truncated=np.zeros(B, dtype=bool),
        plane_twists=np.zeros((B, 4, 3)),
    )
    slot, got = closest_solution(sol, previous, L)
    assert np.array_equal(slot, want_slot)
    assert np.array_equal(got, want, equal_nan=True)
    assert int(np.sum(np.isnan(got[:, 2]))) > 0


def _solve_twists(batch: ContactProblem) -> F64:
    return solve_contacts(batch).twist


def test_batches_on_threads_are_safe_from_other_threads_and_forked_processes(
    scenario: Scenario, part: PartGeometry
) -> None:
    """numba's default thread pool is neither thread- nor fork-safe: concurrent callers and a process forked
    after the pool ran (what `work_pool` does) must still get the serial solver's results, and never hang."""
    import concurrent.futures
    import multiprocessing

    import numba

    batch = stack_problems(random_problems(scenario, part, 200, seed=111, velocity_error_m_s=0.05))
    want = solve_contacts_reference(batch).twist
    assert numba.get_num_threads() >= 1
    assert np.array_equal(solve_contacts(batch).twist, want)  # the pool (if any) has run here
    with concurrent.futures.ThreadPoolExecutor(4) as threads:
        for got in threads.map(_solve_twists, [batch] * 8):
            assert np.array_equal(got, want)
    ctx = multiprocessing.get_context("fork")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=ctx) as procs:
        for got in procs.map(_solve_twists, [batch] * 4, timeout=120):
            assert np.array_equal(got, want)


@pytest.mark.parametrize("disabled", ["", "X86_V4", "X86_V4 X86_V3"], ids=["native", "no-avx512", "no-avx2"])
def test_numpys_dot_order_is_the_kernels_whatever_simd_numpy_dispatches(disabled: str) -> None:
    """The kernels add numpy's 3-term dot as ((t0 + t2) + t1); numpy must do so without AVX-512 or AVX2 too
    (a machine without them would otherwise get other bits than the numpy reference)."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "a = np.array([[1e16, 1.0, -1e16], [1.0, 1e16, -1e16], [1e16, -1e16, 1.0]] * 3)\n"
        "print(np.einsum('...i,...i->...', a, np.ones_like(a))[:3].tolist())\n"
    )
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": disabled}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    from sim_backend.mechanics.compiled_solver import _dot3

    want = [
        _dot3(r[0], r[1], r[2], 1.0, 1.0, 1.0) for r in ([1e16, 1.0, -1e16], [1.0, 1e16, -1e16], [1e16, -1e16, 1.0])
    ]
    assert got == want
    assert want == [1.0, 0.0, 0.0]  # left to right would give [0, 0, 1]: the order is visible in these sums
