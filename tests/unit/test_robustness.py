"""The Monte Carlo robustness check: reproducible, honest about failures, and the bounds hold."""

from __future__ import annotations

import pytest

from messages.scenario import Scenario
from planner.robustness import (
    failure_upper_95,
    rollout_range,
    sample_ranges,
    verification,
    verify_primitive,
)
from planner.rollout import RolloutResult
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR


def test_failure_upper_bound_is_the_rule_of_three_when_nothing_fails() -> None:
    assert failure_upper_95(0, 1000) == pytest.approx(3.0 / 1000, rel=0.01)
    assert failure_upper_95(1000, 1000) == 1.0
    assert 0.05 < failure_upper_95(10, 100) < 0.2


def test_the_same_seed_gives_the_same_verdict(scenario: Scenario) -> None:
    a = verify_primitive(scenario, "x+", 24, seed=5, distance_m=0.3).to_json()
    b = verify_primitive(scenario, "x+", 24, seed=5, distance_m=0.3).to_json()
    assert a == b
    c = verify_primitive(scenario, "x+", 24, seed=6, distance_m=0.3).to_json()
    assert c["observed"] != a["observed"]


def test_sample_ranges_joined_are_the_whole_check(scenario: Scenario) -> None:
    """`verify` rolls out ranges of a primitive's samples in parallel: joined, they are the check of all."""
    assert sample_ranges(10, 4) == [(0, 4), (4, 8), (8, 10)]
    whole = verify_primitive(scenario, "y+", 30, seed=2, distance_m=0.2)
    parts = [rollout_range(scenario, "y+", 30, 2, 0.2, lo, hi) for lo, hi in sample_ranges(30, 7)]
    joined = verification(scenario, "y+", 2, 0.2, None, RolloutResult.concatenate(parts))
    assert joined.to_json() == whole.to_json()
    assert 0 < whole.passed < 30  # some samples fail: the ranges' failures must land in the right places
    with pytest.raises(ValueError, match="outside the 30 samples"):
        rollout_range(scenario, "y+", 30, 2, 0.2, 25, 31)


def test_rotation_primitives_fail_the_force_limit_under_the_rigid_model(scenario: Scenario) -> None:
    """docs/physics.md §3.4: ±θ need 7–80 N against t_max = 5 N; most samples fail Eq. 9, reported as such."""
    v = verify_primitive(scenario, "theta+", 60, seed=0)
    assert v.failures["force"] > 40
    assert v.max_force_N > 7.0
    assert v.passed + sum(v.failures.values()) == 60


@pytest.mark.slow
@pytest.mark.parametrize("distance", [0.5, 1.0])
@pytest.mark.parametrize("name", ["x+", "y+", "x-", "y-"])
def test_translation_outcomes_never_leave_the_corrected_bounds(scenario: Scenario, name: str, distance: float) -> None:
    """Issue #2: `outside_bounds` is 0 for the four translations at d ≤ 1 m with the default scenario."""
    v = verify_primitive(scenario, name, 120, seed=3, distance_m=distance)
    assert v.passed >= 40  # enough samples kept Φ for the check to mean something
    assert v.outside_bounds == 0
    assert v.truncated_steps == 0


@pytest.mark.parametrize("samples", [1, 2, 3, 4, 5])
def test_fewer_samples_than_vertex_support_sets_take_the_first_sets(scenario: Scenario, samples: int) -> None:
    # The L has 4 admissible vertex triples: up to 4 samples are all vertex sets, nothing random to draw.
    result = verify_primitive(scenario, "x+", samples, seed=0)
    assert result.samples == samples
    assert sum(result.failures.values()) + result.passed == samples
    assert int(result.rollout.passed.shape[0]) == samples


def test_a_rotation_without_a_kinematic_bound_is_bounded_by_its_monte_carlo_envelope() -> None:
    """The triangle has no parallel edges: its θ+ (a pivot) has no two-disk bound, its envelope bounds it."""
    tri = load_scenario(SHIPPED_DIR / "triangle_synth.toml")
    v = verify_primitive(tri, "theta+", 120, 7)
    assert v.bounds_source == "envelope"
    assert v.bounds_error is None
    assert v.bounds is not None
    assert v.observed is not None
    assert v.outside_bounds == 0
    for axis in ("x", "y", "theta"):
        lo, hi = getattr(v.bounds, axis)
        seen = getattr(v.observed, axis)
        assert lo < seen[0] <= seen[1] < hi
    # The envelope belongs to the primitive, not to the verify's seed: its samples are fresh to every seed.
    assert verify_primitive(tri, "theta+", 30, 8).bounds == v.bounds
    # A search's early rounds skip it: the samples' own range stands in, counting nothing as outside.
    quick = verify_primitive(tri, "theta+", 30, 8, envelopes=False)
    assert quick.bounds_source == "observed"
    assert quick.outside_bounds == 0
    # The translations keep their closed form.
    assert verify_primitive(tri, "tr225", 20, 7).bounds_source == "closed form"
