"""The Monte Carlo robustness check of §IV-B: is Φ preserved over the uncertainty set?

For one primitive and push distance, N samples of the uncertainty set (`planner.uncertainty`) are rolled out
together under the exact mechanics (`planner.rollout`), Φ is checked at every step in every solution, and the
outcomes of the samples that kept Φ are compared with the reachable-set bound (`planner.bounds`): a sampled
outcome outside the bound means the bound is wrong, and is counted, never hidden.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import betaincinv

from geometry.linalg import F64
from messages.scenario import BoundsForm, Scenario
from planner.bounds import Box, reachable_box
from planner.errors import BoundsError
from planner.primitives import scenario_primitive
from planner.rollout import CAUSES, ProgressFn, RolloutResult, simulate_primitive
from planner.rotation_envelope import bound_envelope
from planner.uncertainty import draw_uncertainty, nominal_uncertainty, primitive_rng


def failure_upper_95(failures: int, samples: int) -> float:
    """One-sided 95 % Clopper–Pearson upper bound on the failure probability (≈ 3/N when none failed)."""
    if samples == 0:
        return 1.0
    if failures >= samples:
        return 1.0
    # beta.ppf(0.95, f + 1, N − f), without importing scipy.stats (0.7 s of every command's start): the same
    # function, bit for bit (checked for every f < N of N up to 10 000).
    return float(betaincinv(failures + 1, samples - failures, 0.95))


@dataclass(frozen=True)
class Verification:
    """Result of the robustness check of one primitive.

    Attributes:
        primitive: primitive name.
        distance_m: robot travel d [m].
        samples: number of samples N.
        seed: the seed of the run.
        passed: samples for which Φ held at every step.
        failures: count of first-failure causes (every cause listed, zeros included).
        observed: range of the passing samples' final poses in the start frame, or None when none passed.
        bounds: the reachable-set bound compared against (None if undefined, see `bounds_error`).
        bounds_form: which form of the bound.
        bounds_error: why the bound is undefined, if it is.
        bounds_source: `closed form` (Eqs. 12–14 corrected or printed), `kinematic` (the two-disk rotation
            bound), `envelope` (the Monte Carlo bound of `planner.rotation_envelope`), `observed` (a search's
            provisional box: the samples' own range, no bound), or None.
        outside_bounds: passing samples whose final pose lies outside the bound.
        max_force_N: largest contact force over every sample, step and solution, at μ_s,max [N].
        multi_solution_steps: (sample, step) pairs with more than one distinct solution.
        solutions_max: most distinct solutions at one step.
        truncated_steps: steps where the solver's root slots overflowed (should be 0).
        rollout: the per-sample outcomes.
    """

    primitive: str
    distance_m: float
    samples: int
    seed: int
    passed: int
    failures: dict[str, int]
    observed: Box | None
    bounds: Box | None
    bounds_form: BoundsForm
    bounds_error: str | None
    bounds_source: str | None
    outside_bounds: int
    max_force_N: float
    multi_solution_steps: int
    solutions_max: int
    truncated_steps: int
    rollout: RolloutResult = field(repr=False, compare=False)

    @property
    def pass_rate(self) -> float:
        """passed / samples."""
        return self.passed / self.samples if self.samples else 0.0

    def to_json(self) -> dict[str, Any]:
        """The `tandem verify --json` record of this primitive."""
        return {
            "primitive": self.primitive,
            "distance_m": self.distance_m,
            "samples": self.samples,
            "seed": self.seed,
            "passed": self.passed,
            "pass_rate": self.pass_rate,
            "failure_upper_95": failure_upper_95(self.samples - self.passed, self.samples),
            "failures": self.failures,
            "observed": None if self.observed is None else self.observed.to_json(),
            "bounds": None if self.bounds is None else self.bounds.to_json(),
            "bounds_form": self.bounds_form,
            "bounds_error": self.bounds_error,
            "bounds_source": self.bounds_source,
            "outside_bounds": self.outside_bounds,
            "max_force": self.max_force_N,
            "multi_solution_steps": self.multi_solution_steps,
            "solutions_max": self.solutions_max,
            "truncated_steps": self.truncated_steps,
        }


def _observed_box(poses: F64, frame_rad: float = 0.0) -> Box | None:
    """The range of `poses` (start frame), taken in a box frame turned by `frame_rad` (the bound's)."""
    if poses.shape[0] == 0:
        return None
    framed = Box((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), frame_rad).in_frame(poses)
    lo, hi = framed.min(axis=0), framed.max(axis=0)
    return Box(
        x=(float(lo[0]), float(hi[0])),
        y=(float(lo[1]), float(hi[1])),
        theta=(float(lo[2]), float(hi[2])),
        frame_rad=frame_rad,
    )


SAMPLES_PER_ITEM = 250
"""Samples of one work item of a parallel `verify`: a primitive's samples are split in ranges of this many so
that the processes (or cluster workers) share the work evenly, whatever the mix of cheap and dear primitives. A
fixed size, not one derived from the number of processes: the items, and so the output, do not depend on it."""


def sample_ranges(samples: int, per_item: int = SAMPLES_PER_ITEM) -> list[tuple[int, int]]:
    """[lo, hi) ranges of `per_item` samples (the last one shorter) covering `samples`."""
    return [(lo, min(lo + per_item, samples)) for lo in range(0, samples, per_item)]


def _checked(scenario: Scenario, primitive: str, samples: int, distance_m: float | None) -> float:
    if samples < 1:
        msg = f"samples must be at least 1, got {samples}"
        raise ValueError(msg)
    _, prim = scenario_primitive(scenario, primitive)
    d = prim.distance_m if distance_m is None else distance_m
    if not d > 0.0:
        msg = f"distance must be > 0 m, got {d}"
        raise ValueError(msg)
    return d


def rollout_range(
    scenario: Scenario,
    primitive: str,
    samples: int,
    seed: int,
    distance_m: float | None = None,
    lo: int = 0,
    hi: int | None = None,
    progress: ProgressFn | None = None,
) -> RolloutResult:
    """The rollout of samples [lo, hi) of the `samples` that `verify_primitive` draws for (seed, primitive).

    All `samples` are drawn (the draws are cheap next to a rollout) and the range is taken from them, so the
    ranges of `sample_ranges`, joined with `RolloutResult.concatenate`, are the rollout of all the samples.

    Raises:
        KeyError: unknown primitive.
        ValueError: samples < 1, a non-positive distance or an empty or out-of-range [lo, hi).
    """
    d = _checked(scenario, primitive, samples, distance_m)
    hi = samples if hi is None else hi
    if not 0 <= lo < hi <= samples:
        msg = f"sample range [{lo}, {hi}) is empty or outside the {samples} samples"
        raise ValueError(msg)
    part, prim = scenario_primitive(scenario, primitive)
    draws = draw_uncertainty(scenario, part, samples, prim.duration_s(d), primitive_rng(seed, primitive))
    if (lo, hi) != (0, samples):
        draws = draws.take(np.arange(lo, hi))
    # Simulate at μ_s,max: Eq. 9 is then checked unscaled; Eq. 10 is rescaled to μ_s,min (see PhiLimits).
    return simulate_primitive(scenario, part, prim, draws, d, scenario.friction.mu_s_range[1], progress=progress)


def primitive_bound(
    scenario: Scenario, primitive: str, distance_m: float, form: BoundsForm | None = None, *, envelopes: bool = True
) -> tuple[Box | None, str]:
    """The reachable-set bound of `primitive` after robot travel `distance_m`, and its source.

    Sources: `closed form` (Eqs. 12–14, or every printed form), `kinematic` (the two-disk rotation bound), and,
    for a corrected rotation without a kinematic bound, `envelope` (its Monte Carlo envelope,
    docs/physics.md §4.3) or, with `envelopes=False`, `observed` with no box (the caller's samples stand in).

    Raises:
        BoundsError: the bound is undefined (a translation whose contacts are too close across the push, a
            printed rotation form that does not apply).
    """
    part, prim = scenario_primitive(scenario, primitive)
    form = form or scenario.bounds.form
    try:
        source = "closed form" if prim.kind == "translation" or form == "printed" else "kinematic"
        return reachable_box(scenario, part, prim, distance_m, form), source
    except BoundsError:
        if prim.kind != "rotation" or form != "corrected":
            raise
    if not envelopes:
        return None, "observed"
    return bound_envelope(scenario, primitive, distance_m).box(distance_m), "envelope"


def verification(
    scenario: Scenario,
    primitive: str,
    seed: int,
    distance_m: float | None,
    form: BoundsForm | None,
    result: RolloutResult,
    *,
    envelopes: bool = True,
) -> Verification:
    """The robustness check's verdict on `result`, the rollout of all of a primitive's samples.

    `envelopes=False` skips the Monte Carlo bound of a rotation without a kinematic one (a search's early
    rounds, where it would cost more than the check): the box is then the samples' own range, for ranking only.
    """
    samples = int(result.cause.shape[0])
    d = _checked(scenario, primitive, max(1, samples), distance_m)
    ok = result.passed
    form = form or scenario.bounds.form
    final = result.final_pose[ok]
    box: Box | None
    source: str | None
    try:
        box, source = primitive_bound(scenario, primitive, d, form, envelopes=envelopes)
        bounds_error = None
    except BoundsError as err:
        box, bounds_error, source = None, str(err), None
    if source == "observed":
        box = _observed_box(final)
    outside = 0 if box is None or source == "observed" else int(np.sum(~box.contains(final)))
    failures = {cause.value: int(np.sum(result.cause == i)) for i, cause in enumerate(CAUSES)}
    return Verification(
        primitive=primitive,
        distance_m=d,
        samples=samples,
        seed=seed,
        passed=int(np.sum(ok)),
        failures=failures,
        observed=_observed_box(final, 0.0 if box is None else box.frame_rad),
        bounds=box,
        bounds_form=form,
        bounds_error=bounds_error,
        bounds_source=source,
        outside_bounds=outside,
        max_force_N=float(np.max(result.max_force_N)),
        multi_solution_steps=int(np.sum(result.multi_solution_steps)),
        solutions_max=int(np.max(result.solutions_max)),
        truncated_steps=int(np.sum(result.truncated_steps)),
        rollout=result,
    )


def verify_primitive(
    scenario: Scenario,
    primitive: str,
    samples: int,
    seed: int,
    distance_m: float | None = None,
    form: BoundsForm | None = None,
    progress: ProgressFn | None = None,
    *,
    envelopes: bool = True,
) -> Verification:
    """Monte Carlo robustness check of one primitive.

    Args:
        scenario: the cell.
        primitive: primitive name.
        samples: number of samples N (≥ 1).
        seed: RNG seed; with the name it fixes every draw.
        distance_m: robot travel d; the primitive's default when None.
        form: bound form to compare against; the scenario's when None.
        progress: called as progress(step, steps).
        envelopes: see `verification`.

    Raises:
        KeyError: unknown primitive.
        ValueError: samples < 1 or a non-positive distance.
    """
    result = rollout_range(scenario, primitive, samples, seed, distance_m, progress=progress)
    return verification(scenario, primitive, seed, distance_m, form, result, envelopes=envelopes)


@dataclass(frozen=True)
class NominalRollout:
    """The nominal primitive under the mechanics alone (nominal supports and friction, no errors).

    Attributes:
        primitive: primitive name.
        distance_m: robot travel [m].
        final: final displacement (dx [m], dy [m], dθ [rad]) in the start frame.
        solutions_max: most distinct solutions at one step.
        max_force_N: largest contact force in any solution at the nominal μ_s [N].
        phi_failure: first Φ violation (cause) at the nominal μ_s, or None.
        phi_failure_step: its step, or None.
        steps: integration steps.
    """

    primitive: str
    distance_m: float
    final: tuple[float, float, float]
    solutions_max: int
    max_force_N: float
    phi_failure: str | None
    phi_failure_step: int | None
    steps: int

    def to_json(self) -> dict[str, Any]:
        """The `tandem rollout --nominal --json` object."""
        return {
            "primitive": self.primitive,
            "distance_m": self.distance_m,
            "final": [self.final[0], self.final[1], math.degrees(self.final[2])],
            "solutions_max": self.solutions_max,
            "max_force": self.max_force_N,
            "phi_failure": self.phi_failure,
            "phi_failure_step": self.phi_failure_step,
            "steps": self.steps,
        }


def rollout_nominal(
    scenario: Scenario, primitive: str, distance_m: float | None = None, progress: ProgressFn | None = None
) -> NominalRollout:
    """Push the nominal primitive for robot travel d under the mechanics alone (Φ checked, not enforced).

    Raises:
        KeyError: unknown primitive.
        ValueError: a non-positive distance.
    """
    part, prim = scenario_primitive(scenario, primitive)
    d = prim.distance_m if distance_m is None else distance_m
    if not d > 0.0:
        msg = f"distance must be > 0 m, got {d}"
        raise ValueError(msg)
    nominal = scenario.friction.mu_s_nominal
    # Φ at the nominal point: its limits use the nominal μ_s only.
    at_nominal = dataclasses.replace(
        scenario, friction=dataclasses.replace(scenario.friction, mu_s_range=(nominal, nominal))
    )
    result = simulate_primitive(
        at_nominal,
        part,
        prim,
        nominal_uncertainty(scenario, part),
        d,
        nominal,
        stop_on_failure=False,
        progress=progress,
    )
    cause = int(result.cause[0])
    pose = result.final_pose[0]
    return NominalRollout(
        primitive=primitive,
        distance_m=d,
        final=(float(pose[0]), float(pose[1]), float(pose[2])),
        solutions_max=int(result.solutions_max[0]),
        max_force_N=float(result.max_force_N[0]),
        phi_failure=None if cause < 0 else CAUSES[cause].value,
        phi_failure_step=None if cause < 0 else int(result.failed_step[0]),
        steps=result.steps,
    )
