"""Reachable sets of the rotation primitives as Monte Carlo envelopes over the push distance.

The corrected rotation bound (`planner.bounds`) is kinematic: it pins the orientation tightly but leaves the
contacts free to be anywhere on their edges, so its COM box is ±0.15–0.25 m wide even for a push of a few
centimetres, and no orientation correction would ever fit a tracking tube. docs/physics.md §5.2 allows the boxes
to come "from Monte Carlo tables of d": one batched rollout of the primitive at its longest distance gives the
pose of every sample at every step, hence the envelope at every shorter distance (robot travel is linear in
time). Every sample counts (not only those that keep Φ), because the tracker executes the primitive whatever
the force check says; the envelope is grown by a margin for the samples not drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geometry.linalg import F64
from messages.scenario import Scenario
from planner.bounds import Box
from planner.primitives import scenario_primitive
from planner.robustness import primitive_rng
from planner.rollout import ProgressFn, StepTrace, simulate_primitive
from planner.uncertainty import draw_uncertainty


@dataclass(frozen=True)
class RotationEnvelope:
    """Per-distance envelope of the true final pose in the sensed start frame.

    Attributes:
        primitive: primitive name.
        distances_m: `(K,)` robot travel at each step end [m], increasing.
        lo: `(K, 3)` smallest (x, y, θ) seen.
        hi: `(K, 3)` largest.
        samples: rollouts behind it.
        margin_m, margin_rad: growth applied in `box`.
    """

    primitive: str
    distances_m: F64
    lo: F64
    hi: F64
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


def rotation_envelope(
    scenario: Scenario, primitive: str, samples: int = 200, seed: int = 0, progress: ProgressFn | None = None
) -> RotationEnvelope:
    """Roll `primitive` out `samples` times at its default distance and tabulate the pose envelope."""
    part, prim = scenario_primitive(scenario, primitive)
    d_max = prim.distance_m
    draws = draw_uncertainty(scenario, part, samples, prim.duration_s(d_max), primitive_rng(seed, primitive))
    lo_rows: list[F64] = []
    hi_rows: list[F64] = []
    travel: list[float] = []

    def record(tr: StepTrace) -> None:
        lo_rows.append(np.min(tr.pose, axis=0))
        hi_rows.append(np.max(tr.pose, axis=0))
        travel.append(tr.time_s * prim.speed)

    result = simulate_primitive(
        scenario,
        part,
        prim,
        draws,
        d_max,
        scenario.friction.mu_s_nominal,
        stop_on_failure=False,
        observer=record,
        progress=progress,
    )
    # The observer sees each step's start; the final poses close the table.
    lo_rows.append(np.min(result.final_pose, axis=0))
    hi_rows.append(np.max(result.final_pose, axis=0))
    travel.append(d_max)
    return RotationEnvelope(
        primitive=primitive,
        distances_m=np.array(travel),
        lo=_running(np.array(lo_rows), np.minimum),
        hi=_running(np.array(hi_rows), np.maximum),
        samples=samples,
        margin_m=0.5 * scenario.errors.E_t_m + 0.01,
        margin_rad=math.radians(1.0),
    )


def _running(rows: F64, op: np.ufunc) -> F64:
    """Element-wise running op over a window of three steps, so the table's step resolution is covered."""
    padded = np.concatenate((rows[:1], rows, rows[-1:]), axis=0)
    return np.asarray(op(op(padded[:-2], padded[1:-1]), padded[2:]))
