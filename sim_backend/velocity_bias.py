"""Piecewise-constant robot velocity errors (docs/physics.md §3.2): |e| ≤ E_v, exponential dwell times."""

from __future__ import annotations

import math

import numpy as np


class VelocityBias:
    """The velocity error of one simulated base, drawn lazily from its own generator (deterministic).

    Each segment lasts an exponential time of mean `dwell_mean_s`; its error vector has a uniform direction and
    a magnitude E_v with probability `boundary_fraction`, else uniform in the disk of radius E_v.
    """

    def __init__(
        self, rng: np.random.Generator, bound_m_s: float, dwell_mean_s: float, boundary_fraction: float
    ) -> None:
        self._rng = rng
        self._bound = bound_m_s
        self._dwell = dwell_mean_s
        self._fraction = boundary_fraction
        self._until = -1.0
        self.value = (0.0, 0.0)

    def at(self, t_s: float) -> tuple[float, float]:
        """The error [m/s; world] during time t (segments advance monotonically with t)."""
        while t_s >= self._until:
            start = max(self._until, 0.0)
            self._until = start + float(self._rng.exponential(self._dwell))
            on_edge = self._rng.random() < self._fraction
            r = self._bound if on_edge else self._bound * math.sqrt(float(self._rng.random()))
            a = float(self._rng.uniform(-math.pi, math.pi))
            self.value = (r * math.cos(a), r * math.sin(a))
        return self.value
