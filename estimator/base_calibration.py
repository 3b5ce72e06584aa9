"""Calibrating one differential-drive base from its commands and the tracker's poses of it.

What a cell's scenario takes on trust (each wheel doing exactly its command, the data sheet's wheel base, a
marker at the axle centre facing the base's heading, a tracker without delay) is fitted here from one drive
through `calibration_pattern`: straight runs both ways, turns in place both ways and arcs, with pauses between.

The model (docs/calibration.md): the wheels run at `scale × command`, ramped at the base's acceleration limit;
the axle centre moves as a unicycle, v = (v_l + v_r)/2, ω = (v_r − v_l)/b; the tracker reports the marker's
pose, the axle pose composed with (m_x, m_y, m_θ), and a pose that arrives at time t shows the base as it was
at t − τ. Fitted by nonlinear least squares over the base's 7 parameters and its start heading (scipy's
`least_squares`, residuals weighted by the tracker's noise; positions as displacements within short windows, so
the start position cancels), with 1σ uncertainties from the Jacobian at the solution scaled by the residuals.

Identifiability: the straight runs give the mean scale and the marker heading against the direction of travel;
the turns give the scales over the wheel base and the marker's offset (it circles the axle); the arcs separate
left from right; the starts and stops give τ. A constant heading error of the tracker for this body is
indistinguishable from the marker's heading offset and is fitted as part of it (what control needs is the sum);
a constant position error in the world frame cancels from the displacements.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from geometry.linalg import F64
from geometry.se2 import relative
from messages.scenario import CalibrationSpec

PARAMETERS = ("left_scale", "right_scale", "wheel_base_m", "marker_x_m", "marker_y_m", "marker_theta_rad", "latency_s")
"""The fitted parameters, in the order of `BaseCalibration.values`."""

DRIFT_ALLOWANCE_M = 0.1
"""Room the pattern keeps inside the free area for the base's errors (it drives open-loop between homings) [m]."""

SIM_STEP_S = 0.01
"""The fit integrates the base's motion at this step [s] (the simulated world's own tracker step)."""


@dataclass(frozen=True)
class Segment:
    """One piece of the pattern: wheel speeds held for a while.

    Attributes:
        left_m_s, right_m_s: wheel speed commands [m/s].
        duration_s: how long [s].
        label: what the piece is for (`forward`, `turn+`, `pause` …).
    """

    left_m_s: float
    right_m_s: float
    duration_s: float
    label: str


@dataclass(frozen=True)
class Recording:
    """What one calibration drive saw.

    Attributes:
        command_t_s: `(K,)` when each command was sent [s; the commanding process's clock].
        commands: `(K, 2)` the wheel speeds sent (after the driver's quantisation) [m/s], held until the next.
        pose_t_s: `(N,)` when each tracker pose arrived [s; the same clock].
        poses: `(N, 3)` the tracker's pose of the base's marker (x [m], y [m], θ [rad]; θ unwrapped or not).
    """

    command_t_s: F64
    commands: F64
    pose_t_s: F64
    poses: F64


@dataclass(frozen=True)
class BaseCalibration:
    """A fitted base.

    Attributes:
        values: the parameters, in `PARAMETERS` order.
        sigma: their 1σ uncertainties, same order.
        residual_m: RMS position residual [m].
        residual_rad: RMS heading residual [rad].
        samples: tracker poses fitted.
        converged: the solver reports convergence.
    """

    values: tuple[float, ...]
    sigma: tuple[float, ...]
    residual_m: float
    residual_rad: float
    samples: int
    converged: bool

    def value(self, name: str) -> float:
        """One parameter by name."""
        return self.values[PARAMETERS.index(name)]

    def to_json(self) -> dict[str, object]:
        """Values and 1σ by name (the marker heading in degrees, the latency in ms), and the residuals."""
        out: dict[str, object] = {}
        for name, v, s in zip(PARAMETERS, self.values, self.sigma, strict=True):
            if name == "marker_theta_rad":
                out["marker_theta_deg"] = {"value": math.degrees(v), "sigma": math.degrees(s)}
            elif name == "latency_s":
                out["latency_ms"] = {"value": 1e3 * v, "sigma": 1e3 * s}
            else:
                out[name] = {"value": v, "sigma": s}
        out["residual_rms_m"] = self.residual_m
        out["residual_rms_deg"] = math.degrees(self.residual_rad)
        out["samples"] = self.samples
        out["converged"] = self.converged
        return out


def calibration_pattern(
    free_radius_m: float,
    robot_radius_m: float,
    wheel_base_m: float,
    speed_m_s: float = 0.4,
    pause_s: float = 1.0,
    repeats: int = 3,
) -> list[Segment]:
    """The drive: every piece returns to where it began, and the base's disk stays within `free_radius_m`.

    Raises:
        ValueError: the free area leaves no room for the straight runs (less than 0.2 m of travel).
    """
    # What the base's own errors may add to a nominal straight run before it is driven home: a few per cent of
    # scale, the velocity error's drift, the homing's own miss.
    reach = free_radius_m - robot_radius_m - DRIFT_ALLOWANCE_M
    if reach < 0.2:
        msg = (
            f"a free area of radius {free_radius_m:g} m leaves {max(reach, 0.0):.2f} m of travel for a robot of "
            f"radius {robot_radius_m:g} m ({DRIFT_ALLOWANCE_M:g} m kept for its errors); the pattern needs 0.2 m "
            "(give a larger --free-radius-m)"
        )
        raise ValueError(msg)
    u = speed_m_s
    straight = min(reach, 0.8) / u
    spin_wheel = 0.5 * wheel_base_m * 1.0  # 1 rad/s in place
    spin = 2.0 * math.pi / 1.0
    # Arcs with the inner wheel at half speed: radius 1.5 b, a quarter turn and back, or less where the quarter
    # circle's chord (its farthest point from the start) would leave the reach.
    radius = 1.5 * wheel_base_m
    sweep = min(0.5 * math.pi, 2.0 * math.asin(min(1.0, reach / (2.0 * radius))))
    arc = sweep / (0.5 * u / wheel_base_m)
    rest = Segment(0.0, 0.0, pause_s, "pause")
    # Repeated: the base's velocity error (E_v) is a slow drift that only averaging over pieces takes out.
    # Each pair returns nominally to where it began; what the base's errors leave is driven back by `HOME`.
    piece = [
        Segment(u, u, straight, "forward"),
        rest,
        Segment(-u, -u, straight, "backward"),
        rest,
        HOME,
        Segment(-spin_wheel, spin_wheel, spin, "turn+"),
        rest,
        Segment(spin_wheel, -spin_wheel, spin, "turn-"),
        rest,
        HOME,
        Segment(0.5 * u, u, arc, "arc+"),
        rest,
        Segment(-0.5 * u, -u, arc, "arc+ back"),
        rest,
        HOME,
        Segment(u, 0.5 * u, arc, "arc-"),
        rest,
        Segment(-u, -0.5 * u, arc, "arc- back"),
        rest,
        HOME,
    ]
    return [rest, *(piece * repeats)]


HOME = Segment(0.0, 0.0, 0.0, "home")
"""A place in the pattern where the drive returns the base to its start pose, as the tracker sees it
(`home_segments`), so that open-loop errors do not add up from piece to piece."""


def home_segments(
    now: Sequence[float],
    start: Sequence[float],
    wheel_base_m: float,
    speed_m_s: float = 0.15,
    turn_rate_rad_s: float = 1.0,
    pause_s: float = 0.5,
) -> list[Segment]:
    """Turn, straight, turn (nominal kinematics) from the tracked pose `now` back to `start`; forwards or
    backwards, whichever turns less. Within 2 cm of the start only the heading is turned back."""
    dx, dy = start[0] - now[0], start[1] - now[1]
    dist = math.hypot(dx, dy)
    out: list[Segment] = []
    heading = now[2]

    def turn(by: float) -> None:
        by = math.remainder(by, 2.0 * math.pi)
        if abs(by) > 1e-3:
            w = 0.5 * wheel_base_m * turn_rate_rad_s * math.copysign(1.0, by)
            out.extend((Segment(-w, w, abs(by) / turn_rate_rad_s, "home turn"), Segment(0.0, 0.0, pause_s, "pause")))

    if dist > 0.02:
        bearing = math.atan2(dy, dx)
        forward = abs(math.remainder(bearing - heading, 2.0 * math.pi)) <= 0.5 * math.pi
        face = bearing if forward else bearing + math.pi
        turn(face - heading)
        heading = face
        v = speed_m_s if forward else -speed_m_s
        out.extend((Segment(v, v, dist / speed_m_s, "home straight"), Segment(0.0, 0.0, pause_s, "pause")))
    turn(start[2] - heading)
    return out


def _wheel_speeds(command_t: F64, commands: F64, scales: tuple[float, float], accel: float, grid: F64) -> F64:
    """`(len(grid), 2)` actual wheel speeds on `grid`: each command × its scale, reached at `accel`.

    As the simulated base (and a base whose firmware ramps once per command) does it: over a command's period the
    wheels go from where they were toward the scaled command by at most `accel × period`, and the base moves at
    the mean of the two speeds.
    """
    target = (commands * np.asarray(scales)).tolist()
    periods = np.diff(command_t, append=command_t[-1] + (command_t[-1] - command_t[-2])).tolist()
    # Python floats in a plain loop: the ramp is sequential, and numpy's per-call cost on 2-element rows was
    # most of a fit's time.
    mean: list[tuple[float, float]] = []
    left = right = 0.0
    for (tl, tr), period in zip(target, periods, strict=True):
        step = accel * period
        new_left = left + max(-step, min(step, tl - left))
        new_right = right + max(-step, min(step, tr - right))
        mean.append((0.5 * (left + new_left), 0.5 * (right + new_right)))
        left, right = new_left, new_right
    # A grid point that is a command's time up to rounding belongs to that command (the grid and the command
    # times are sums of different steps).
    idx = np.searchsorted(command_t, grid + 1e-9, side="right") - 1
    out = np.array(mean)[np.clip(idx, 0, len(command_t) - 1)]
    out[idx < 0] = 0.0
    return out


def simulate_marker(
    params: Sequence[float] | F64, start: Sequence[float], rec: Recording, accel_m_s2: float, times: F64
) -> F64:
    """The marker pose `(len(times), 3)` the model predicts at the arrival `times`."""
    left_scale, right_scale, b, mx, my, mth, tau = params
    t0 = float(rec.command_t_s[0])
    grid = t0 + SIM_STEP_S * np.arange(math.ceil((float(times.max()) - t0) / SIM_STEP_S) + 2)
    wheels = _wheel_speeds(rec.command_t_s, rec.commands, (left_scale, right_scale), accel_m_s2, grid)
    v = 0.5 * (wheels[:, 0] + wheels[:, 1])
    om = (wheels[:, 1] - wheels[:, 0]) / b
    psi = start[2] + np.concatenate(([0.0], np.cumsum(om[:-1] * SIM_STEP_S)))
    mid = psi + 0.5 * om * SIM_STEP_S
    x = start[0] + np.concatenate(([0.0], np.cumsum((v * np.cos(mid))[:-1] * SIM_STEP_S)))
    y = start[1] + np.concatenate(([0.0], np.cumsum((v * np.sin(mid))[:-1] * SIM_STEP_S)))
    seen = times - tau
    xs, ys, ps = (np.interp(seen, grid, a) for a in (x, y, psi))
    c, s = np.cos(ps), np.sin(ps)
    return np.stack([xs + c * mx - s * my, ys + s * mx + c * my, ps + mth], axis=1)


def fit_base(
    rec: Recording,
    wheel_base_m: float,
    accel_m_s2: float,
    position_noise_m: float = 0.003,
    heading_noise_rad: float = 0.005,
    window_s: float = 1.0,
) -> BaseCalibration:
    """Fit the base's parameters and start heading to one recording (least squares, nominal start values).

    Raises:
        ValueError: fewer tracker poses than 3 per parameter, or none after the first command.
    """
    keep = rec.pose_t_s >= rec.command_t_s[0]
    times, poses = rec.pose_t_s[keep], np.array(rec.poses[keep], dtype=np.float64)
    n_free = len(PARAMETERS) + 1
    if len(times) < 3 * n_free:
        msg = f"{len(times)} tracker poses of the base during its drive; the fit needs at least {3 * n_free}"
        raise ValueError(msg)
    poses[:, 2] = np.unwrap(poses[:, 2])
    first = poses[0]

    # Positions are compared as displacements within windows of `window_s` from each window's first pose: the
    # base's own velocity error (E_v, a slow drift in the world frame) would otherwise add up over the drive and
    # pull the fit after it. Headings do not drift (the error is a translation) and are compared whole.
    window = np.floor((times - times[0]) / window_s).astype(np.int64)
    anchor = np.searchsorted(window, window, side="left")
    moved = anchor != np.arange(len(times))

    def residuals(p: F64) -> F64:
        pred = simulate_marker(p[:7], (0.0, 0.0, p[7]), rec, accel_m_s2, times)
        dp = (pred[:, :2] - pred[anchor, :2]) - (poses[:, :2] - poses[anchor, :2])
        dth = np.remainder(pred[:, 2] - poses[:, 2] + math.pi, 2.0 * math.pi) - math.pi
        return np.concatenate(
            [dp[moved, 0] / position_noise_m, dp[moved, 1] / position_noise_m, dth / heading_noise_rad]
        )

    # The start heading is the eighth unknown; the start position cancels from the displacements.
    x0 = np.array([1.0, 1.0, wheel_base_m, 0.0, 0.0, 0.0, 0.0, first[2]])
    lo = np.array([0.5, 0.5, 0.5 * wheel_base_m, -0.5, -0.5, -math.pi, -0.5, -np.inf])
    hi = np.array([1.5, 1.5, 2.0 * wheel_base_m, 0.5, 0.5, math.pi, 1.0, np.inf])
    # Finite-difference steps of ~1 ms in τ and ~0.1 mm in the lengths: the model is interpolated on a 10 ms grid.
    diff = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 2e-2, 1e-6])
    sol = least_squares(residuals, x0, bounds=(lo, hi), x_scale="jac", diff_step=diff, method="trf")
    r = sol.fun
    n = len(times)
    dof = max(1, len(r) - n_free)
    s2 = float(r @ r) / dof
    # The residuals of one window share its stretch of the base's velocity error, so they count as one window's
    # worth of independent data, not as that many samples: the covariance is inflated by samples per window.
    per_window = n / (int(window.max()) + 1)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2 * per_window
        sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sigma = np.full(n_free, np.inf)
    n_pos = 2 * int(moved.sum())
    res_m = float(np.sqrt(np.mean((r[:n_pos] * position_noise_m) ** 2)))
    res_rad = float(np.sqrt(np.mean((r[n_pos:] * heading_noise_rad) ** 2)))
    return BaseCalibration(
        values=tuple(float(v) for v in sol.x[:7]),
        sigma=tuple(float(s) for s in sigma[:7]),
        residual_m=res_m,
        residual_rad=res_rad,
        samples=n,
        converged=bool(sol.success),
    )


def calibration_spec(body: str, fit: BaseCalibration) -> CalibrationSpec:
    """The scenario's `[calibration.<body>]` from a fit (a negative latency, within its noise of 0, as 0)."""
    return CalibrationSpec(
        body,
        left_scale=fit.value("left_scale"),
        right_scale=fit.value("right_scale"),
        wheel_base_m=fit.value("wheel_base_m"),
        marker=(fit.value("marker_x_m"), fit.value("marker_y_m"), fit.value("marker_theta_rad")),
        latency_s=max(0.0, fit.value("latency_s")),
        residual_m=fit.residual_m,
        residual_rad=fit.residual_rad,
        scale_sigma=max(fit.sigma[0], fit.sigma[1]),
    )


def part_marker(known: Sequence[float], sensed: Sequence[float]) -> tuple[float, float, float]:
    """The part's marker pose in its drawing frame, from the part placed at a `known` pose (world: against a
    fixture's corner, say) and the tracker's mean pose of it there, `sensed`: known⁻¹ ∘ sensed."""
    x, y, th = relative((known[0], known[1], known[2]), (sensed[0], sensed[1], sensed[2]))
    return (x, y, th)
