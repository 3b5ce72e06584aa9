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
        return _shape(self.length_m, self.speed_m_s, self.accel_m_s2)[0]

    @property
    def ramp_s(self) -> float:
        """Duration of the acceleration phase [s]."""
        return _shape(self.length_m, self.speed_m_s, self.accel_m_s2)[1]

    @property
    def duration_s(self) -> float:
        """Total duration [s]."""
        return _shape(self.length_m, self.speed_m_s, self.accel_m_s2)[2]

    def at(self, t_s: float) -> tuple[float, float]:
        """(distance travelled [m], speed [m/s]) at time t after the start, clamped to [0, duration]."""
        return trapezoid_at(self.length_m, self.speed_m_s, self.accel_m_s2, t_s)


def _shape(length_m: float, speed_m_s: float, accel_m_s2: float) -> tuple[float, float, float]:
    """(peak speed [m/s], ramp duration [s], total duration [s]) of a rest-to-rest trapezoid."""
    peak = min(speed_m_s, math.sqrt(accel_m_s2 * length_m))
    ramp = peak / accel_m_s2
    if peak <= 0.0:
        return peak, ramp, 0.0
    cruise = length_m - peak * peak / accel_m_s2
    return peak, ramp, 2.0 * ramp + max(cruise, 0.0) / peak


def trapezoid_at(length_m: float, speed_m_s: float, accel_m_s2: float, t_s: float) -> tuple[float, float]:
    """`Trapezoid(length_m, speed_m_s, accel_m_s2).at(t_s)` without the object (a schedule's reference evaluates
    this every control tick)."""
    a = accel_m_s2
    peak, ramp, total = _shape(length_m, speed_m_s, a)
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
