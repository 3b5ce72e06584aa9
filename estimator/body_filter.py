"""Tracker samples of one rigid body → a pose estimate: outliers, staleness, unwrapped angle, velocity, sensing.

Pure given its inputs: every call takes the time it is made at (`t_ns`, the tracker's or sim clock), nothing
reads a clock. Scalar `math` throughout, because this runs once per body per tracker frame.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

from geometry.se2 import wrap_angle
from geometry.units import NS
from messages.control import Event


@dataclass(frozen=True)
class FilterLimits:
    """Gates and windows of a body filter.

    Attributes:
        max_speed_m_s: a sample implying a faster motion than this (beyond the noise allowance) is an outlier.
        max_spin_rad_s: the same for rotation.
        position_noise_m: the tracker's position error bound; two good samples may differ by twice it.
        angle_noise_rad: the tracker's orientation error bound.
        stale_after_s: the estimate is stale when the last good sample is older.
        velocity_window_s: velocities are fitted over this much history.
        history_s: how much history is kept (≥ every window asked for).
        recover_after: this many consecutive mutually consistent outliers are taken as a real jump.
    """

    max_speed_m_s: float
    max_spin_rad_s: float
    position_noise_m: float
    angle_noise_rad: float
    stale_after_s: float
    velocity_window_s: float = 0.2
    history_s: float = 2.0
    recover_after: int = 5


@dataclass(frozen=True)
class BodyEstimate:
    """The estimate of one body at a query time.

    Attributes:
        name: body name.
        t_ns: time of the newest good sample [ns].
        x_m, y_m: position [m; world].
        theta_rad: orientation, unwrapped (continuous across ±π) [rad].
        vx_m_s, vy_m_s: velocity [m/s; world] (0 with fewer than two samples).
        omega_rad_s: spin [rad/s].
        age_s: query time minus `t_ns` [s].
        stale: `age_s` exceeds the staleness limit.
        samples: samples behind the pose (the sensing window), 1 for the newest-sample estimate.
    """

    name: str
    t_ns: int
    x_m: float
    y_m: float
    theta_rad: float
    vx_m_s: float
    vy_m_s: float
    omega_rad_s: float
    age_s: float
    stale: bool
    samples: int


class BodyFilter:
    """Filter of one body's tracker samples."""

    def __init__(self, name: str, limits: FilterLimits) -> None:
        self.name = name
        self.limits = limits
        self._history: deque[tuple[int, float, float, float]] = deque()
        self._rejected: list[tuple[int, float, float, float]] = []
        self.outliers = 0

    def update(self, t_ns: int, x_m: float, y_m: float, theta_rad: float) -> Event | None:
        """Take one sample; returns an `outlier` event when it is rejected."""
        lim = self.limits
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(theta_rad)):
            self.outliers += 1
            return Event(t_ns, f"estimator.{self.name}", "outlier", "non-finite sample")
        if not self._history:
            self._history.append((t_ns, x_m, y_m, theta_rad))
            return None
        t0, x0, y0, th0 = self._history[-1]
        dt = (t_ns - t0) / NS
        if dt <= 0.0:
            self.outliers += 1
            return Event(t_ns, f"estimator.{self.name}", "outlier", f"sample not newer than the last ({dt:+.4f} s)")
        theta_u = th0 + wrap_angle(theta_rad - th0)
        jump = math.hypot(x_m - x0, y_m - y0)
        turn = abs(theta_u - th0)
        if jump > lim.max_speed_m_s * dt + 2.0 * lim.position_noise_m or turn > (
            lim.max_spin_rad_s * dt + 2.0 * lim.angle_noise_rad
        ):
            return self._reject(t_ns, x_m, y_m, theta_u, jump, turn, dt)
        self._rejected.clear()
        self._append(t_ns, x_m, y_m, theta_u)
        return None

    def _reject(self, t_ns: int, x: float, y: float, theta_u: float, jump: float, turn: float, dt: float) -> Event:
        lim = self.limits
        self.outliers += 1
        self._rejected.append((t_ns, x, y, theta_u))
        detail = f"jump {jump * 100:.1f} cm / {math.degrees(turn):.1f}° in {dt * 1e3:.0f} ms"
        # A run of outliers that agree with each other is the body really being somewhere else (moved by hand,
        # re-acquired after occlusion): restart from them rather than reject forever.
        if len(self._rejected) >= lim.recover_after and self._consistent(self._rejected[-lim.recover_after :]):
            run = self._rejected[-lim.recover_after :]
            self._history.clear()
            self._rejected.clear()
            for sample in run:
                self._append(*sample)
            return Event(t_ns, f"estimator.{self.name}", "reacquired", f"restarted after {len(run)} outliers")
        return Event(t_ns, f"estimator.{self.name}", "outlier", detail)

    def _consistent(self, run: list[tuple[int, float, float, float]]) -> bool:
        lim = self.limits
        for (ta, xa, ya, tha), (tb, xb, yb, thb) in itertools.pairwise(run):
            dt = (tb - ta) / NS
            if math.hypot(xb - xa, yb - ya) > lim.max_speed_m_s * dt + 2.0 * lim.position_noise_m:
                return False
            if abs(wrap_angle(thb - tha)) > lim.max_spin_rad_s * dt + 2.0 * lim.angle_noise_rad:
                return False
        return True

    def _append(self, t_ns: int, x: float, y: float, theta_u: float) -> None:
        self._history.append((t_ns, x, y, theta_u))
        horizon = t_ns - int(self.limits.history_s * NS)
        while self._history and self._history[0][0] < horizon:
            self._history.popleft()

    def _velocity(self, t_end: int) -> tuple[float, float, float]:
        """Least-squares slope of x, y, θ over the velocity window ending at `t_end`."""
        start = t_end - int(self.limits.velocity_window_s * NS)
        pts = [s for s in self._history if s[0] >= start]
        if len(pts) < 2:
            return 0.0, 0.0, 0.0
        n = len(pts)
        tm = sum(p[0] for p in pts) / n
        ts = [(p[0] - tm) / NS for p in pts]
        den = sum(t * t for t in ts)
        if den <= 0.0:
            return 0.0, 0.0, 0.0
        vx = sum(t * p[1] for t, p in zip(ts, pts, strict=True)) / den
        vy = sum(t * p[2] for t, p in zip(ts, pts, strict=True)) / den
        om = sum(t * p[3] for t, p in zip(ts, pts, strict=True)) / den
        return vx, vy, om

    def estimate(self, t_ns: int) -> BodyEstimate | None:
        """The newest good sample with a fitted velocity; None before the first sample."""
        if not self._history:
            return None
        t0, x, y, th = self._history[-1]
        vx, vy, om = self._velocity(t0)
        age = (t_ns - t0) / NS
        return BodyEstimate(self.name, t0, x, y, th, vx, vy, om, age, age > self.limits.stale_after_s, 1)

    def sense(self, t_ns: int, window_s: float) -> BodyEstimate | None:
        """The average pose over the last `window_s` of good samples (the paper senses, then acts).

        Returns None when no good sample lies in the window.
        """
        start = t_ns - int(window_s * NS)
        pts = [s for s in self._history if start < s[0] <= t_ns]
        if not pts:
            return None
        n = len(pts)
        t0 = pts[-1][0]
        vx, vy, om = self._velocity(t0)
        age = (t_ns - t0) / NS
        return BodyEstimate(
            self.name,
            t0,
            sum(p[1] for p in pts) / n,
            sum(p[2] for p in pts) / n,
            sum(p[3] for p in pts) / n,
            vx,
            vy,
            om,
            age,
            age > self.limits.stale_after_s,
            n,
        )
