"""Reachable sets of the rotation primitives as Monte Carlo envelopes over the push distance.

The corrected rotation bound (`planner.bounds`) is kinematic: it pins the orientation tightly but leaves the
contacts free to be anywhere on their edges, so its COM box is ±0.15–0.25 m wide even for a push of a few
centimetres, and no orientation correction would ever fit a tracking tube. docs/physics.md §5.2 allows the boxes
to come "from Monte Carlo tables of d": one batched rollout of the primitive at its longest distance gives the
pose of every sample at every step, hence the envelope at every shorter distance (robot travel is linear in
time). Every sample counts (not only those that keep Φ), because the tracker executes the primitive whatever
the force check says; the envelope is grown by a margin for the samples not drawn.

The same envelope is the reachable-set *bound* of a rotation whose geometry has no kinematic bound (edges that
are not parallel and facing, one edge pushed by both robots, a pivot: docs/physics.md §4.3). `bound_envelope`
draws its samples from a stream of their own, fixed by the primitive's name alone (never the seed of a
`verify`), over the three corners of the support-friction range, so every sample a verify or a search later
draws is fresh to it: with none of N fresh samples outside, the one-sided 95 % upper bound on the probability
that an outcome leaves the bound is 1 − 0.05^(1/N) (0.3 % for N = 1000).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from geometry.linalg import F64
from messages.scenario import Scenario
from planner.bounds import Box
from planner.primitives import scenario_primitive
from planner.rollout import ProgressFn, StepTrace, simulate_primitive
from planner.uncertainty import draw_uncertainty, primitive_rng


@dataclass(frozen=True)
class RotationEnvelope:
    """Per-distance envelope of the true final pose in the sensed start frame.

    Attributes:
        primitive: primitive name.
        distances_m: `(K,)` robot travel at each step end [m], increasing.
        lo: `(K, 3)` smallest (x, y, θ) seen.
        hi: `(K, 3)` largest.
        mean: `(K, 3)` the samples' mean (x, y, θ): the primitive's typical turn at each distance.
        samples: rollouts behind it.
        margin_m, margin_rad: growth applied in `box`.
    """

    primitive: str
    distances_m: F64
    lo: F64
    hi: F64
    mean: F64
    samples: int
    margin_m: float
    margin_rad: float

    def box(self, distance_m: float) -> Box:
        """The envelope at the first tabulated distance ≥ d, grown by the margins."""
        k = int(np.searchsorted(self.distances_m, distance_m - 1e-12))
        k = min(k, len(self.distances_m) - 1)
        lo, hi = self.lo[k], self.hi[k]
        m, a = self.margin_m, self.margin_rad
        return Box(
            x=(float(lo[0]) - m, float(hi[0]) + m),
            y=(float(lo[1]) - m, float(hi[1]) + m),
            theta=(float(lo[2]) - a, float(hi[2]) + a),
        )

    def turn_rad(self, distance_m: float) -> float:
        """The mean turn after robot travel `distance_m` (interpolated) [rad]."""
        return float(np.interp(distance_m, self.distances_m, self.mean[:, 2]))

    def distance_for_turn(self, turn_rad: float) -> float:
        """The robot travel whose mean turn is `|turn_rad|`, capped at the tabulated distance [m]."""
        turned = np.maximum.accumulate(np.abs(self.mean[:, 2]))
        want = min(abs(turn_rad), float(turned[-1]))
        return float(np.interp(want, turned, self.distances_m))


def rotation_envelope(
    scenario: Scenario, primitive: str, samples: int = 200, seed: int = 0, progress: ProgressFn | None = None
) -> RotationEnvelope:
    """Roll `primitive` out `samples` times at its default distance and tabulate the pose envelope."""
    _, prim = scenario_primitive(scenario, primitive)
    return _envelope(
        scenario,
        primitive,
        prim.distance_m,
        [(samples, scenario.friction.mu_s_nominal, primitive_rng(seed, primitive))],
        progress,
    )


BOUND_SAMPLES = 240
"""Rollouts behind a bound envelope (a third at each of μ_s,min, nominal and μ_s,max)."""


def bound_rng(primitive: str, part: int) -> np.random.Generator:
    """The generator of a bound envelope's samples: a stream no verify or search seed draws from."""
    return np.random.default_rng(np.random.SeedSequence([0xB0D, zlib.crc32(primitive.encode("ascii")), part]))


def bound_envelope(scenario: Scenario, primitive: str, distance_m: float) -> RotationEnvelope:
    """The reachable-set bound of `primitive` up to robot travel `distance_m`, as a Monte Carlo envelope.

    Deterministic in the scenario and the primitive: its samples come from `bound_rng`, not from a seed.
    """
    lo, hi = scenario.friction.mu_s_range
    third = BOUND_SAMPLES // 3
    runs = [(third, mu, bound_rng(primitive, k)) for k, mu in enumerate((lo, scenario.friction.mu_s_nominal, hi))]
    return _envelope(scenario, primitive, distance_m, runs, None)


def _envelope(
    scenario: Scenario,
    primitive: str,
    d_max: float,
    runs: list[tuple[int, float, np.random.Generator]],
    progress: ProgressFn | None,
) -> RotationEnvelope:
    """The envelope over `runs` = (samples, support friction μ_s, generator) rollouts up to travel `d_max`."""
    part, prim = scenario_primitive(scenario, primitive)
    lo_runs, hi_runs, sum_runs = [], [], []
    travel: list[float] = []
    total = 0
    for samples, mu_s, rng in runs:
        draws = draw_uncertainty(scenario, part, samples, prim.duration_s(d_max), rng)
        lo_rows: list[F64] = []
        hi_rows: list[F64] = []
        sum_rows: list[F64] = []
        travel = []

        def record(
            tr: StepTrace,
            lo_rows: list[F64] = lo_rows,
            hi_rows: list[F64] = hi_rows,
            sum_rows: list[F64] = sum_rows,
            travel: list[float] = travel,
        ) -> None:
            lo_rows.append(np.min(tr.pose, axis=0))
            hi_rows.append(np.max(tr.pose, axis=0))
            sum_rows.append(np.sum(tr.pose, axis=0))
            travel.append(tr.time_s * prim.speed)

        result = simulate_primitive(
            scenario, part, prim, draws, d_max, mu_s, stop_on_failure=False, observer=record, progress=progress
        )
        # The observer sees each step's start; the final poses close the table.
        lo_rows.append(np.min(result.final_pose, axis=0))
        hi_rows.append(np.max(result.final_pose, axis=0))
        sum_rows.append(np.sum(result.final_pose, axis=0))
        travel.append(d_max)
        lo_runs.append(np.array(lo_rows))
        hi_runs.append(np.array(hi_rows))
        sum_runs.append(np.array(sum_rows))
        total += samples
    return RotationEnvelope(
        primitive=primitive,
        distances_m=np.array(travel),
        lo=_running(np.min(lo_runs, axis=0), np.minimum),
        hi=_running(np.max(hi_runs, axis=0), np.maximum),
        mean=np.sum(sum_runs, axis=0) / total,
        samples=total,
        margin_m=0.5 * scenario.errors.E_t_m + 0.01,
        margin_rad=math.radians(1.0),
    )


def _running(rows: F64, op: np.ufunc) -> F64:
    """Element-wise running op over a window of three steps, so the table's step resolution is covered."""
    padded = np.concatenate((rows[:1], rows, rows[-1:]), axis=0)
    return np.asarray(op(op(padded[:-2], padded[1:-1]), padded[2:]))
