"""A simulated overhead tracker: true poses in, noisy `TrackerFrame`s out.

Each body's error is a constant bias (a calibration error, |δp| ≤ f E_t, |δθ| ≤ f E_θ) plus per-frame jitter
(|δp| ≤ (1 − f) E_t, |δθ| ≤ (1 − f) E_θ), f = `bias_fraction`, so every reported pose is within the sensing
bounds E_t, E_θ of the paper. Bodies drop out of frames with `dropout_probability`; frames are delivered after
`latency_s` (the lockstep loop holds them back).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import cast

import numpy as np

from messages.scenario import ErrorSpec, TrackerSpec
from messages.tracker import BodyPose, TrackerFrame
from sim_backend.cell_errors import Pose, marker_pose

_TWO_PI = 2.0 * math.pi  # the value `2.0 * math.pi * u` multiplies by first


def _in_disk(rng: np.random.Generator, radius: float) -> tuple[float, float]:
    r = radius * math.sqrt(float(rng.random()))
    a = float(rng.uniform(-math.pi, math.pi))
    return r * math.cos(a), r * math.sin(a)


class SimTracker:
    """Noisy poses of named bodies, deterministic for a given generator."""

    _BLOCK = 4096

    def __init__(
        self,
        spec: TrackerSpec,
        errors: ErrorSpec,
        names: tuple[str, ...],
        rng: np.random.Generator,
        markers: Mapping[str, Pose] | None = None,
    ) -> None:
        """Args: `markers`: where each body's marker sits in its frame (`CellErrors.markers`; left out: at its
        origin): the tracker reports the marker's pose, as a real one does."""
        self.spec = spec
        self._markers = dict(markers or {})
        self.names = names
        self._rng = rng
        f = spec.bias_fraction
        self._bias = {
            n: (*_in_disk(rng, f * errors.E_t_m), float(rng.uniform(-1, 1)) * f * errors.E_theta_rad) for n in names
        }
        self._jitter_m = (1.0 - f) * errors.E_t_m
        self._jitter_rad = (1.0 - f) * errors.E_theta_rad
        self._seq = 0
        # A flat list of Python floats, four per body and frame (the rows of the drawn block, in order): indexing
        # numpy rows and arithmetic on numpy scalars cost several times Python's, and a list of rows would be
        # thousands of small lists for the garbage collector to walk. The values are the same doubles.
        self._draws: list[float] = []
        self._used = 0  # draws consumed (4 per body and frame)

    @property
    def biases(self) -> dict[str, tuple[float, float, float]]:
        """Per-body constant errors (δx [m], δy [m], δθ [rad])."""
        return dict(self._bias)

    def _refill(self) -> list[float]:
        # Drawn in blocks: one generator call per block instead of four per body and frame. random(4 B) draws
        # the values random((B, 4)) does, in row order.
        self._draws = cast(list[float], self._rng.random(4 * self._BLOCK).tolist())
        self._used = 0
        return self._draws

    def samples(self, truth: dict[str, tuple[float, float, float]]) -> list[tuple[str, float, float, float]]:
        """The next frame's bodies as (name, x, y, θ), without building the frame (the lockstep's fast path).

        Draws and counts exactly as `capture`, which is this wrapped in a `TrackerFrame`.
        """
        bodies = []
        dropout = self.spec.dropout_probability
        jitter_m, jitter_rad = self._jitter_m, self._jitter_rad
        bias = self._bias
        markers = self._markers
        draws, used = self._draws, self._used
        for name in self.names:
            if used >= len(draws):
                draws = self._refill()
                used = 0
            u0, u1, u2, u3 = draws[used : used + 4]
            used += 4
            if dropout > 0.0 and u3 < dropout:
                continue
            x, y, th = truth[name] if name not in markers else marker_pose(truth[name], markers[name])
            bx, by, bth = bias[name]
            r = jitter_m * math.sqrt(u0)
            a = _TWO_PI * u1
            jth = jitter_rad * (2.0 * u2 - 1.0)
            bodies.append((name, x + bx + r * math.cos(a), y + by + r * math.sin(a), th + bth + jth))
        self._used = used
        self._seq += 1
        return bodies

    @property
    def seq(self) -> int:
        """Frames taken so far (the `seq` of the last one)."""
        return self._seq

    def capture(self, t_ns: int, truth: dict[str, tuple[float, float, float]]) -> TrackerFrame:
        """A frame of the bodies in `truth` at time `t_ns`."""
        bodies = tuple(BodyPose(*b) for b in self.samples(truth))
        return TrackerFrame(t_ns=t_ns, seq=self._seq, bodies=bodies)


class FrameDelay:
    """When each frame reaches the cell: its capture time plus the tracker's latency plus a jitter, in order.

    A tracker's frames come over one link: a late one holds back the ones after it rather than being overtaken.
    """

    def __init__(self, latency_s: float, jitter_s: float, rng: np.random.Generator) -> None:
        self._latency_ns = round(latency_s * 1e9)
        self._jitter_ns = jitter_s * 1e9
        self._rng = rng
        self._last_ns = -(2**62)

    def delivery_ns(self, captured_ns: int) -> int:
        """The delivery time of a frame captured at `captured_ns` (never before the previous frame's)."""
        at = captured_ns + self._latency_ns
        if self._jitter_ns > 0.0:
            at += round(self._jitter_ns * float(self._rng.random()))
        self._last_ns = max(self._last_ns, at)
        return self._last_ns
