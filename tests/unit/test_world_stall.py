"""A base pushes with at most its traction limit: where the rigid contact asks more, the base stalls (an event
`stall`, no force above the limit) instead of the kilonewton jams of infinitely strong robots."""

from __future__ import annotations

import dataclasses

from messages.scenario import Scenario
from tandem.lockstep.simulation import run_trial


def _with_limit(scenario: Scenario, limit_N: float) -> Scenario:
    return dataclasses.replace(scenario, base=dataclasses.replace(scenario.base, push_force_max_N=limit_N))


def test_a_jammed_rotation_stalls_a_base_at_its_limit(scenario: Scenario) -> None:
    # Trial 8 of theta+ (seed 1) squeezes the part between the two sliding contacts late in the push.
    limit = scenario.base.push_force_max_N
    assert limit == 30.0
    result = run_trial(scenario, "theta+", 0.5, seed=1, trial=8, box=None)
    assert result.events.get("stall", 0) >= 1
    assert sum(result.stall_steps) >= 1
    assert result.max_force_N <= limit
    assert result.rigid_force_max_N > limit
    # Infinitely strong bases push through the same jam with the rigid model's force.
    strong = run_trial(_with_limit(scenario, 1e9), "theta+", 0.5, seed=1, trial=8, box=None)
    assert "stall" not in strong.events
    assert strong.stall_steps == (0, 0)
    assert strong.max_force_N > limit


def test_a_push_under_the_limit_is_unchanged_by_it(scenario: Scenario) -> None:
    # x+ never needs more than ~2 N: the limit changes no bit of the trial.
    ours = run_trial(scenario, "x+", 0.5, seed=0, trial=0, box=None)
    strong = run_trial(_with_limit(scenario, 1e9), "x+", 0.5, seed=0, trial=0, box=None)
    assert ours.max_force_N < 5.0
    assert ours.to_json() == strong.to_json()
