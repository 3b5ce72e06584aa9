"""The lockstep loop's components as they were before their fast paths, verbatim: what tests compare them to.

Only tests import this module. Each piece is the previous implementation (git history: ae3c3e1) with only
its name changed; the fast paths must reproduce every value bit for bit.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections import deque

import numpy as np

from estimator.body_filter import BodyEstimate, FilterLimits
from executor.follower import FollowerGains, FollowerOutput
from executor.profile import Trapezoid
from executor.trajectory import Reference, _facing, segment_end, segment_point, segment_profile
from geometry.linalg import F64, sum_in_order
from geometry.se2 import wrap_angle
from geometry.units import NS
from messages.control import Event, Schedule, SegmentKind
from messages.scenario import ErrorSpec, TrackerSpec
from messages.tracker import BodyPose, TrackerFrame
from sim_backend.mechanics.contact_types import ContactMode
from sim_backend.mechanics.stepper import ContactState, solve_state_persistent
from sim_backend.tracker import _in_disk
from sim_backend.world import SimWorld


class ReferenceBodyFilter:
    """`estimator.body_filter.BodyFilter` before its history became parallel lists."""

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
        tm = sum(p[0] for p in pts) / n  # integers [ns]: exact on every Python
        ts = [(p[0] - tm) / NS for p in pts]
        den = sum_in_order(t * t for t in ts)
        if den <= 0.0:
            return 0.0, 0.0, 0.0
        vx = sum_in_order(t * p[1] for t, p in zip(ts, pts, strict=True)) / den
        vy = sum_in_order(t * p[2] for t, p in zip(ts, pts, strict=True)) / den
        om = sum_in_order(t * p[3] for t, p in zip(ts, pts, strict=True)) / den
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
            sum_in_order(p[1] for p in pts) / n,
            sum_in_order(p[2] for p in pts) / n,
            sum_in_order(p[3] for p in pts) / n,
            vx,
            vy,
            om,
            age,
            age > self.limits.stale_after_s,
            n,
        )


class ReferenceSimTracker:
    """`sim_backend.tracker.SimTracker` before its draws became Python floats."""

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


def reference_original(schedule: Schedule, t_ns: int) -> Reference:
    """`executor.trajectory.reference` before it was built on `reference_values`."""
    tau = (t_ns - schedule.t0_ns) / NS
    segs = schedule.segments
    if tau < segs[0].start_s:
        first = segs[0]
        x, y, d = segment_point(first, 0.0)
        facing = first.start_angle_rad if first.kind is SegmentKind.TURN else _facing(d, first.reverse)
        return Reference(x, y, 0.0, 0.0, facing, 0.0, first.reverse, -1, False, False)
    for i, seg in enumerate(segs):
        if tau <= seg.start_s + seg.duration_s:
            local = tau - seg.start_s
            if seg.kind is SegmentKind.HOLD:
                return Reference(seg.x_m, seg.y_m, 0.0, 0.0, seg.heading_rad, 0.0, seg.reverse, i, seg.push, False)
            if seg.kind is SegmentKind.TURN:
                sweep = wrap_angle(seg.heading_rad - seg.start_angle_rad)
                rate = sweep / seg.duration_s if seg.duration_s > 0.0 else 0.0
                facing = seg.start_angle_rad + rate * local
                return Reference(seg.x_m, seg.y_m, 0.0, 0.0, facing, rate, seg.reverse, i, seg.push, False)
            s_m, v = segment_profile(seg).at(local)
            x, y, d = segment_point(seg, s_m)
            rate = seg.turn * v / seg.radius_m if seg.kind is SegmentKind.ARC else 0.0
            return Reference(
                x, y, v * math.cos(d), v * math.sin(d), _facing(d, seg.reverse), rate, seg.reverse, i, seg.push, False
            )
    last = segs[-1]
    x, y, d = segment_end(last)
    return Reference(x, y, 0.0, 0.0, _facing(d, last.reverse), 0.0, last.reverse, len(segs), False, True)


def follow_original(x_m: float, y_m: float, psi_rad: float, ref: Reference, gains: FollowerGains) -> FollowerOutput:
    """`executor.follower.follow` before it was built on `follow_values`."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    k = gains.gain_per_s
    if ref.vx_m_s == 0.0 and ref.vy_m_s == 0.0 and not ref.push:
        ex, ey = ref.x_m - x_m, ref.y_m - y_m
        v = k * (c * ex + s * ey)
        omega = ref.facing_rate_rad_s + k * wrap_angle(ref.facing_rad - psi_rad)
    else:
        ell = -gains.offset_m if ref.reverse else gains.offset_m
        px, py = x_m + ell * c, y_m + ell * s
        fc, fs = math.cos(ref.facing_rad), math.sin(ref.facing_rad)
        pdx, pdy = ref.x_m + ell * fc, ref.y_m + ell * fs
        ex, ey = pdx - px, pdy - py
        # Feedforward of the point: the centre's velocity plus ℓ times the turning of the reference facing.
        ux = ref.vx_m_s - ell * ref.facing_rate_rad_s * fs + k * ex
        uy = ref.vy_m_s + ell * ref.facing_rate_rad_s * fc + k * ey
        v = c * ux + s * uy
        omega = (-s * ux + c * uy) / ell
    speed_limited = False
    if ref.push and abs(v) > gains.push_speed_max_m_s:
        scale = gains.push_speed_max_m_s / abs(v)
        v, omega = v * scale, omega * scale
        speed_limited = True
    half = 0.5 * gains.wheel_base_m
    right, left = v + omega * half, v - omega * half
    peak = max(abs(left), abs(right))
    wheel_saturated = peak > gains.wheel_speed_max_m_s
    if wheel_saturated:
        scale = gains.wheel_speed_max_m_s / peak
        left, right, v, omega = left * scale, right * scale, v * scale, omega * scale
    return FollowerOutput(left, right, v, omega, math.hypot(ex, ey), speed_limited, wheel_saturated)


def trapezoid_shape_original(self: Trapezoid) -> tuple[float, float, float]:
    """(peak_m_s, ramp_s, duration_s) as `Trapezoid`'s properties computed them, before `profile._shape`."""
    peak = min(self.speed_m_s, math.sqrt(self.accel_m_s2 * self.length_m))
    ramp = peak / self.accel_m_s2
    if peak <= 0.0:
        return peak, ramp, 0.0
    cruise = self.length_m - peak * peak / self.accel_m_s2
    return peak, ramp, 2.0 * ramp + max(cruise, 0.0) / peak


def trapezoid_at_original(self: Trapezoid, t_s: float) -> tuple[float, float]:
    """`Trapezoid.at` with its properties, before `profile.trapezoid_at`."""
    peak, ramp, total = trapezoid_shape_original(self)
    a = self.accel_m_s2
    if t_s <= 0.0 or total <= 0.0:
        return 0.0, 0.0
    if t_s >= total:
        return self.length_m, 0.0
    if t_s < ramp:
        return 0.5 * a * t_s * t_s, a * t_s
    if t_s > total - ramp:
        left = total - t_s
        return self.length_m - 0.5 * a * left * left, a * left
    return 0.5 * peak * ramp + peak * (t_s - ramp), peak


def _advance(x: float, y: float, th: float, vx: float, vy: float, om: float, dt: float) -> tuple[float, float, float]:
    """Exact motion under a constant body twist (velocity rotating with the body), scalar."""
    a = om * dt
    if abs(a) < 1e-9:
        sa, ca = dt, 0.5 * a * dt
    else:
        sa, ca = math.sin(a) / om, (1.0 - math.cos(a)) / om
    return x + sa * vx - ca * vy, y + ca * vx + sa * vy, th + a


class ReferenceWorld(SimWorld):
    """`sim_backend.world.SimWorld` with its step as it was: numpy arrays built element by element, `_advance`."""

    def _ramp(self, dt: float) -> None:
        step = self.scenario.base.wheel_accel_max_m_s2 * dt
        for r in self.robots:
            r.left_m_s += max(-step, min(step, r.cmd_left_m_s - r.left_m_s))
            r.right_m_s += max(-step, min(step, r.cmd_right_m_s - r.right_m_s))

    def solve(self, dt: float) -> ContactState | None:
        """Ramp the wheels over `dt` and solve the contact problem for the step's average robot velocities.

        Returns None (part at rest) when neither robot can reach the part's circumscribed circle in this step.
        """
        b = self.scenario.base.wheel_base_m
        before = [(r.left_m_s, r.right_m_s) for r in self.robots]
        self._ramp(dt)
        t = self.t_s
        centres = np.empty((1, 2, 2))
        vel = np.empty((1, 2, 2))
        spins = np.empty((1, 2))
        for j, r in enumerate(self.robots):
            left = 0.5 * (before[j][0] + r.left_m_s)
            right = 0.5 * (before[j][1] + r.right_m_s)
            v = 0.5 * (left + right)
            om = (right - left) / b
            ex, ey = self._bias[j].at(t)
            self._motion[j] = (v, om, ex, ey)
            centres[0, j] = (r.x_m, r.y_m)
            # Velocity of the disk centre in the world: the unicycle's plus the base's velocity error.
            vel[0, j] = (v * math.cos(r.psi_rad) + ex, v * math.sin(r.psi_rad) + ey)
            spins[0, j] = om
        if self._far(dt):
            # Neither disk can reach the part within this step: it stays at rest, no contact problem to solve.
            self.state = None
            self._twist = (0.0, 0.0, 0.0)
            return None
        settings = self._settings if dt == self._settings.dt_s else dataclasses.replace(self._settings, dt_s=dt)
        pose = np.array([self.part_pose])
        state = solve_state_persistent(pose, centres, vel, self._batch, settings, self.state, robot_spins=spins)
        self.state = state
        tw = state.twist[0]
        self._twist = (float(tw[0]), float(tw[1]), float(tw[2]))
        self._log(state)
        return state

    def _far(self, dt: float) -> bool:
        reach = self.part.circumradius_m + self.scenario.robot.radius_m + self.scenario.mechanics.contact_gap_m
        px, py, _ = self.part_pose
        for j, r in enumerate(self.robots):
            v, _, ex, ey = self._motion[j]
            travel = (abs(v) + math.hypot(ex, ey)) * dt
            if math.hypot(r.x_m - px, r.y_m - py) <= reach + travel:
                return False
        return True

    def _log(self, state: ContactState) -> None:
        log = self.log
        log.steps += 1
        log.enumerations += int(state.complete)
        c = int(state.chosen[0])
        if c < 0:
            log.no_solution_steps += 1
            return
        modes = state.modes
        if modes is not None and modes != (ContactMode.SEP, ContactMode.SEP):
            key = f"{modes[0].label}/{modes[1].label}"
            log.modes[key] = log.modes.get(key, 0) + 1
        force = float(np.max(state.solutions.force_max[0, c]))
        log.max_force_N = max(log.max_force_N, force if math.isfinite(force) else log.max_force_N)

    def advance(self, dt: float) -> None:
        """Move robots and part over `dt` with the velocities of the last `solve`."""
        for j, r in enumerate(self.robots):
            v, om, ex, ey = self._motion[j]
            # The unicycle's velocity turns with its heading; the velocity error is a plain translation.
            x, y, psi = _advance(r.x_m, r.y_m, r.psi_rad, v * math.cos(r.psi_rad), v * math.sin(r.psi_rad), om, dt)
            r.x_m, r.y_m, r.psi_rad = x + ex * dt, y + ey * dt, psi
        self.part_pose = _advance(*self.part_pose, *self._twist, dt)
        self.t_ns += round(dt * NS)
