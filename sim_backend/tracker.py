"""A simulated overhead tracker: true poses in, noisy `TrackerFrame`s out.

Each body's error is a constant bias (a calibration error, |δp| ≤ f E_t, |δθ| ≤ f E_θ) plus per-frame jitter
(|δp| ≤ (1 − f) E_t, |δθ| ≤ (1 − f) E_θ), f = `bias_fraction`, so every reported pose is within the sensing
bounds E_t, E_θ of the paper. Bodies drop out of frames with `dropout_probability`; frames are delivered after
`latency_s` (the lockstep loop holds them back).
"""

from __future__ import annotations

import math

import numpy as np

from geometry.linalg import F64
from messages.scenario import ErrorSpec, TrackerSpec
from messages.tracker import BodyPose, TrackerFrame


def _in_disk(rng: np.random.Generator, radius: float) -> tuple[float, float]:
    r = radius * math.sqrt(float(rng.random()))
    a = float(rng.uniform(-math.pi, math.pi))
    return r * math.cos(a), r * math.sin(a)


class SimTracker:
    """Noisy poses of named bodies, deterministic for a given generator."""

    _BLOCK = 4096

    def __init__(self, spec: TrackerSpec, errors: ErrorSpec, names: tuple[str, ...], rng: np.random.Generator) -> None:
        self.spec = spec
        self.names = names
        self._rng = rng
        f = spec.bias_fraction
        self._bias = {
            n: (*_in_disk(rng, f * errors.E_t_m), float(rng.uniform(-1, 1)) * f * errors.E_theta_rad) for n in names
        }
        self._jitter_m = (1.0 - f) * errors.E_t_m
        self._jitter_rad = (1.0 - f) * errors.E_theta_rad
        self._seq = 0
        self._draws = np.empty((0, 4))
        self._used = 0

    @property
    def biases(self) -> dict[str, tuple[float, float, float]]:
        """Per-body constant errors (δx [m], δy [m], δθ [rad])."""
        return dict(self._bias)

    def _next(self) -> F64:
        if self._used >= len(self._draws):
            # Drawn in blocks: one generator call per block instead of four per body and frame.
            self._draws = self._rng.random((self._BLOCK, 4))
            self._used = 0
        row: F64 = self._draws[self._used]
        self._used += 1
        return row

    def capture(self, t_ns: int, truth: dict[str, tuple[float, float, float]]) -> TrackerFrame:
        """A frame of the bodies in `truth` at time `t_ns`."""
        bodies = []
        for name in self.names:
            u = self._next()
            if self.spec.dropout_probability > 0.0 and u[3] < self.spec.dropout_probability:
                continue
            x, y, th = truth[name]
            bx, by, bth = self._bias[name]
            r = self._jitter_m * math.sqrt(u[0])
            a = 2.0 * math.pi * u[1]
            jth = self._jitter_rad * (2.0 * u[2] - 1.0)
            bodies.append(BodyPose(name, x + bx + r * math.cos(a), y + by + r * math.sin(a), th + bth + jth))
        self._seq += 1
        return TrackerFrame(t_ns=t_ns, seq=self._seq, bodies=tuple(bodies))
