"""Tracker samples of one rigid body → a pose estimate: outliers, staleness, unwrapped angle, velocity, sensing.

Pure given its inputs: every call takes the time it is made at (`t_ns`, the tracker's or sim clock), nothing
reads a clock. Scalar `math` throughout, because this runs once per body per tracker frame.
"""

from __future__ import annotations

import bisect
import itertools
import math
import operator
from dataclasses import dataclass

from geometry.linalg import sum_in_order
from geometry.se2 import wrap_angle
from geometry.units import NS
from messages.control import Event

# 2π as wrap_angle forms it (2.0 * math.pi, exact), for the inlined unwrap.
_TWO_PI = 2.0 * math.pi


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
    """Filter of one body's tracker samples.

    The history is kept as four parallel lists (time, x, y, unwrapped θ) with a moving start index rather than a
    deque of tuples: a window is then a slice found by bisection, and the sums over it run in C (`sum`, `map`),
    in the same order as before. Bisection needs the times in order, which they are unless samples arrive out of
    order around a re-acquisition; then (`_ordered` False) windows are found by a scan, as the deque was.
    """

    def __init__(self, name: str, limits: FilterLimits) -> None:
        self.name = name
        self._limits = limits
        self._source = f"estimator.{name}"
        self._t: list[int] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._th: list[float] = []
        self._head = 0  # index of the oldest live sample
        self._ordered = True
        self._rejected: list[tuple[int, float, float, float]] = []
        self.outliers = 0
        # The gates' constant terms and the windows in ns, computed once as every call computed them.
        self._max_speed = limits.max_speed_m_s
        self._max_spin = limits.max_spin_rad_s
        self._jump_slack = 2.0 * limits.position_noise_m
        self._turn_slack = 2.0 * limits.angle_noise_rad
        self._history_ns = int(limits.history_s * NS)
        self._velocity_ns = int(limits.velocity_window_s * NS)

    @property
    def limits(self) -> FilterLimits:
        """The gates and windows (fixed: the filter keeps terms derived from them)."""
        return self._limits

    def update(self, t_ns: int, x_m: float, y_m: float, theta_rad: float) -> Event | None:
        """Take one sample; returns an `outlier` event when it is rejected."""
        # x − x is 0.0 for a finite x and NaN (≠ 0) for ±inf or NaN: one comparison instead of three isfinite calls.
        if (x_m - x_m) + (y_m - y_m) + (theta_rad - theta_rad) != 0.0:
            self.outliers += 1
            return Event(t_ns, self._source, "outlier", "non-finite sample")
        ts = self._t
        if self._head == len(ts):
            # The first sample is taken as it is, not trimmed (only later appends drop expired samples).
            self._clear()
            self._t.append(t_ns)
            self._x.append(x_m)
            self._y.append(y_m)
            self._th.append(theta_rad)
            return None
        dt = (t_ns - ts[-1]) / NS
        if dt <= 0.0:
            self.outliers += 1
            return Event(t_ns, self._source, "outlier", f"sample not newer than the last ({dt:+.4f} s)")
        th0 = self._th[-1]
        d = theta_rad - th0
        theta_u = th0 + (d - _TWO_PI * math.floor((d + math.pi) / _TWO_PI))  # th0 + wrap_angle(d), inlined
        jump = math.hypot(x_m - self._x[-1], y_m - self._y[-1])
        turn = abs(theta_u - th0)
        if jump > self._max_speed * dt + self._jump_slack or turn > (self._max_spin * dt + self._turn_slack):
            return self._reject(t_ns, x_m, y_m, theta_u, jump, turn, dt)
        if self._rejected:
            self._rejected.clear()
        # `_append`, inlined for the common case (t_ns is newer than the newest sample, so order holds).
        ts.append(t_ns)
        self._x.append(x_m)
        self._y.append(y_m)
        self._th.append(theta_u)
        horizon = t_ns - self._history_ns
        head = self._head
        if ts[head] < horizon:
            # In steady state one sample expires per sample taken; `_trim` drops any further ones and compacts.
            head += 1
            if head > 512 or head == len(ts) or ts[head] < horizon:
                self._trim(head, horizon)
            else:
                self._head = head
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
            self._clear()
            self._rejected.clear()
            for sample in run:
                self._append(*sample)
            return Event(t_ns, self._source, "reacquired", f"restarted after {len(run)} outliers")
        return Event(t_ns, self._source, "outlier", detail)

    def _consistent(self, run: list[tuple[int, float, float, float]]) -> bool:
        lim = self.limits
        for (ta, xa, ya, tha), (tb, xb, yb, thb) in itertools.pairwise(run):
            dt = (tb - ta) / NS
            if math.hypot(xb - xa, yb - ya) > lim.max_speed_m_s * dt + 2.0 * lim.position_noise_m:
                return False
            if abs(wrap_angle(thb - tha)) > lim.max_spin_rad_s * dt + 2.0 * lim.angle_noise_rad:
                return False
        return True

    def _clear(self) -> None:
        self._t, self._x, self._y, self._th = [], [], [], []
        self._head = 0
        self._ordered = True

    def _append(self, t_ns: int, x: float, y: float, theta_u: float) -> None:
        ts = self._t
        if self._head < len(ts) and t_ns < ts[-1]:
            self._ordered = False
        ts.append(t_ns)
        self._x.append(x)
        self._y.append(y)
        self._th.append(theta_u)
        self._trim(self._head, t_ns - self._history_ns)

    def _trim(self, head: int, horizon: int) -> None:
        # Drop samples older than the history from the front (only the front, as a deque's popleft did).
        ts = self._t
        n = len(ts)
        while head < n and ts[head] < horizon:
            head += 1
        if head > 512 and 2 * head > n:
            del ts[:head], self._x[:head], self._y[:head], self._th[:head]
            head = 0
        self._head = head

    def _columns(self, i: int, j: int) -> tuple[list[int], list[float], list[float], list[float]]:
        return self._t[i:j], self._x[i:j], self._y[i:j], self._th[i:j]

    def _picked(self, keep: list[int]) -> tuple[list[int], list[float], list[float], list[float]]:
        return (
            [self._t[k] for k in keep],
            [self._x[k] for k in keep],
            [self._y[k] for k in keep],
            [self._th[k] for k in keep],
        )

    def _velocity(self, t_end: int) -> tuple[float, float, float]:
        """Least-squares slope of x, y, θ over the velocity window ending at `t_end`."""
        start = t_end - self._velocity_ns
        ts_ns, head = self._t, self._head
        if self._ordered:
            tw, xw, yw, thw = self._columns(bisect.bisect_left(ts_ns, start, head), len(ts_ns))
        else:
            tw, xw, yw, thw = self._picked([k for k in range(head, len(ts_ns)) if ts_ns[k] >= start])
        n = len(tw)
        if n < 2:
            return 0.0, 0.0, 0.0
        tm = sum(tw) / n  # integers [ns]: exact on every Python
        ts = [(t - tm) / NS for t in tw]
        # Added left to right from 0 on every Python (geometry.linalg.sum_in_order); map(mul) forms the products.
        den = sum_in_order(map(operator.mul, ts, ts))
        if den <= 0.0:
            return 0.0, 0.0, 0.0
        vx = sum_in_order(map(operator.mul, ts, xw)) / den
        vy = sum_in_order(map(operator.mul, ts, yw)) / den
        om = sum_in_order(map(operator.mul, ts, thw)) / den
        return vx, vy, om

    def estimate(self, t_ns: int) -> BodyEstimate | None:
        """The newest good sample with a fitted velocity; None before the first sample."""
        if self._head == len(self._t):
            return None
        t0, x, y, th = self._t[-1], self._x[-1], self._y[-1], self._th[-1]
        vx, vy, om = self._velocity(t0)
        age = (t_ns - t0) / NS
        return BodyEstimate(self.name, t0, x, y, th, vx, vy, om, age, age > self.limits.stale_after_s, 1)

    def newest_pose(self, t_ns: int) -> tuple[float, float, float, bool] | None:
        """(x, y, θ, stale) of `estimate(t_ns)` without the velocity fit (what a controller reads); None before
        the first sample."""
        if self._head == len(self._t):
            return None
        age = (t_ns - self._t[-1]) / NS
        return self._x[-1], self._y[-1], self._th[-1], age > self.limits.stale_after_s

    def sense(self, t_ns: int, window_s: float) -> BodyEstimate | None:
        """The average pose over the last `window_s` of good samples (the paper senses, then acts).

        Returns None when no good sample lies in the window.
        """
        start = t_ns - int(window_s * NS)
        ts_ns, head = self._t, self._head
        if self._ordered:
            i = bisect.bisect_right(ts_ns, start, head)
            tw, xw, yw, thw = self._columns(i, max(i, bisect.bisect_right(ts_ns, t_ns, head)))
        else:
            tw, xw, yw, thw = self._picked([k for k in range(head, len(ts_ns)) if start < ts_ns[k] <= t_ns])
        if not tw:
            return None
        n = len(tw)
        t0 = tw[-1]
        vx, vy, om = self._velocity(t0)
        age = (t_ns - t0) / NS
        return BodyEstimate(
            self.name,
            t0,
            sum_in_order(xw) / n,
            sum_in_order(yw) / n,
            sum_in_order(thw) / n,
            vx,
            vy,
            om,
            age,
            age > self.limits.stale_after_s,
            n,
        )
