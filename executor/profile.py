"""Trapezoidal speed profiles: accelerate, cruise, decelerate, from rest to rest."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Trapezoid:
    """A rest-to-rest speed law over a path length.

    Attributes:
        length_m: path length L [m] (≥ 0).
        speed_m_s: cruise speed v [m/s] (> 0).
        accel_m_s2: acceleration and deceleration a [m/s²] (> 0).
    """

    length_m: float
    speed_m_s: float
    accel_m_s2: float

    @property
    def peak_m_s(self) -> float:
        """Highest speed reached: v, or sqrt(a L) for a short path (a triangle)."""
        return min(self.speed_m_s, math.sqrt(self.accel_m_s2 * self.length_m))

    @property
    def ramp_s(self) -> float:
        """Duration of the acceleration phase [s]."""
        return self.peak_m_s / self.accel_m_s2

    @property
    def duration_s(self) -> float:
        """Total duration [s]."""
        peak = self.peak_m_s
        if peak <= 0.0:
            return 0.0
        cruise = self.length_m - peak * peak / self.accel_m_s2
        return 2.0 * self.ramp_s + max(cruise, 0.0) / peak

    def at(self, t_s: float) -> tuple[float, float]:
        """(distance travelled [m], speed [m/s]) at time t after the start, clamped to [0, duration]."""
        return trapezoid_at(self.length_m, self.speed_m_s, self.accel_m_s2, t_s)


def trapezoid_at(length_m: float, speed_m_s: float, accel_m_s2: float, t_s: float) -> tuple[float, float]:
    """`Trapezoid(length_m, speed_m_s, accel_m_s2).at(t_s)` without the object.

    The properties' arithmetic, inlined: a schedule's reference evaluates this every control tick.
    """
    a = accel_m_s2
    peak = min(speed_m_s, math.sqrt(a * length_m))
    if peak <= 0.0:
        return 0.0, 0.0  # duration 0
    cruise = length_m - peak * peak / a
    ramp = peak / a
    total = 2.0 * ramp + max(cruise, 0.0) / peak
    if t_s <= 0.0 or total <= 0.0:
        return 0.0, 0.0
    if t_s >= total:
        return length_m, 0.0
    if t_s < ramp:
        return 0.5 * a * t_s * t_s, a * t_s
    if t_s > total - ramp:
        left = total - t_s
        return length_m - 0.5 * a * left * left, a * left
    return 0.5 * peak * ramp + peak * (t_s - ramp), peak
