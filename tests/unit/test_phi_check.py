"""The compiled Φ check returns the numpy form's cause and force on every sample of real rollout steps."""

from __future__ import annotations

import dataclasses

import numpy as np

from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.phi_check import phi_violations, phi_violations_reference
from planner.primitives import scenario_primitive
from planner.rollout import CAUSES, PhiLimits, StepTrace, simulate_primitive
from planner.uncertainty import draw_uncertainty, primitive_rng


def test_every_step_of_a_rollout_gets_the_reference_cause_and_force(scenario: Scenario, part: PartGeometry) -> None:
    """+θ and −X at 150 samples, every step, every sample: causes equal, forces bit-equal (NaN too)."""
    seen: set[int] = set()
    steps = 0
    for name in ("theta+", "x-"):
        _, prim = scenario_primitive(scenario, name)
        limits = PhiLimits.from_scenario(scenario, part, scenario.friction.mu_s_range[1])
        draws = draw_uncertainty(scenario, part, 150, prim.duration_s(0.4), primitive_rng(5, name))

        def check(trace: StepTrace, prim: object = prim, limits: PhiLimits = limits) -> None:
            nonlocal steps
            args = (trace.state.solutions, trace.state.geometry, prim.edges, prim.edge_lengths, limits)  # type: ignore[attr-defined]
            cause, force = phi_violations(*args)
            want_cause, want_force = phi_violations_reference(*args)
            assert np.array_equal(cause, want_cause)
            assert np.array_equal(force, want_force, equal_nan=True)
            seen.update(int(c) for c in cause)
            steps += 1

        simulate_primitive(scenario, part, prim, draws, 0.4, scenario.friction.mu_s_range[1], observer=check)
    assert steps > 100
    assert -1 in seen
    assert len(seen - {-1}) >= 2  # real failures of more than one cause were compared


def test_each_cause_and_its_precedence(scenario: Scenario, part: PartGeometry) -> None:
    """Hand-made slots: each flag alone, then all at once (the first in `CAUSES` order wins), NaN forces."""
    _, prim = scenario_primitive(scenario, "x+")
    limits = PhiLimits.from_scenario(scenario, part, 0.3)
    from sim_backend.mechanics.contact_problem import ContactGeometry
    from sim_backend.mechanics.contact_types import ContactSolutions

    B, C = 7, 5
    valid = np.ones((B, C), dtype=bool)
    valid[0] = False  # no solution
    ln = np.full((B, C, 2), 10.0)
    ln[2, 3, 1] = 0.0  # a weak contact
    fm = np.ones((B, C, 2))
    fm[3, 1, 0] = 1e6  # too much force
    fm[6, 2, 1] = np.nan
    tw = np.zeros((B, C, 3))
    tw[4, 4, 0] = 10.0  # too fast
    edge = np.tile(prim.edges, (B, 1))
    edge[1, 0] += 1  # off its edge
    arc = np.tile(0.5 * prim.edge_lengths, (B, 1))
    z = np.zeros((B, C, 2))
    sol = ContactSolutions(valid, valid, tw, ln, z, ln, ln, fm, np.zeros((C, 2), np.int8), np.zeros(B, bool), z)
    geo = ContactGeometry(np.zeros((B, 2)), np.zeros((B, 2, 2)), np.zeros((B, 2, 2)), edge, arc, np.zeros((B, 2), bool))
    cause, force = phi_violations(sol, geo, prim.edges, prim.edge_lengths, limits)
    names = [CAUSES[c].value if c >= 0 else None for c in cause]
    assert names == ["no_solution", "vertex", "contact", "force", "speed", None, None]
    assert np.isnan(force[6])
    want = phi_violations_reference(sol, geo, prim.edges, prim.edge_lengths, limits)
    assert np.array_equal(cause, want[0])
    assert np.array_equal(force, want[1], equal_nan=True)
    every = dataclasses.replace(sol, valid=np.ones((B, C), dtype=bool))
    edge[:] = prim.edges[0] + 1
    assert set(phi_violations(every, geo, prim.edges, prim.edge_lengths, limits)[0]) == {1}
