"""Point-offset feedback-linearised trajectory following of a differential-drive robot (docs/physics.md §6.1).

Unicycle ẋ = v cos ψ, ẏ = v sin ψ, ψ̇ = ω. The point p = c + ℓ (cos ψ, sin ψ) has ṗ = M(ψ) (v, ω) with
det M = ℓ ≠ 0, so (v, ω) = M⁻¹ (ṗ_d + k (p_d − p)) makes the error obey ė = −k e. Driving backwards, the point is
taken behind the axle (ℓ → −ℓ): it then again leads the motion, which keeps the heading's internal dynamics
stable. The reference of the point is the centre reference plus ℓ along the reference facing.

A stationary reference (hold, turn in place, before the start, after the end) is regulated differently: the
point-offset law controls only the point, so with the point held the centre may rest anywhere on a circle of
radius ℓ around it, and turning in place lets it drift (in simulation a robot ended 0.2 m from its planned spot,
against a fixture). There the centre is held and the heading tracked instead: v = k (c_d − c)·u_ψ,
ω = ψ̇_d + k wrap(ψ_d − ψ). The centre error lateral to the heading is left to the next moving segment (a
unicycle cannot correct it in place): under a sideways velocity error it grows at E_v (1 cm/s) during a hold.

Wheel speeds v ± ω b/2 are saturated by scaling both by one factor, which keeps the path curvature. Limits that
bite are returned as flags so the caller can raise events: nothing is clamped silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from executor.trajectory import Reference
from geometry.se2 import wrap_angle


@dataclass(frozen=True)
class FollowerGains:
    """Follower settings.

    Attributes:
        gain_per_s: k [1/s].
        offset_m: ℓ [m] (> 0).
        wheel_base_m: b [m].
        wheel_speed_max_m_s: wheel limit [m/s].
        push_speed_max_m_s: speed cap while pushing (Eq. 8) [m/s].
        left_scale, right_scale: the calibrated wheel speed per commanded (the controller sends speed / scale).
        latency_s: the calibrated delay of the tracker's poses: the controller follows the reference that far
            ahead, from the pose predicted that far ahead [s].
    """

    gain_per_s: float
    offset_m: float
    wheel_base_m: float
    wheel_speed_max_m_s: float
    push_speed_max_m_s: float
    left_scale: float = 1.0
    right_scale: float = 1.0
    latency_s: float = 0.0


@dataclass(frozen=True)
class FollowerOutput:
    """Wheel speeds and which limits were applied.

    Attributes:
        left_m_s, right_m_s: wheel speeds [m/s].
        v_m_s, omega_rad_s: the commanded unicycle inputs after limits.
        error_m: distance of the controlled point (the centre, for a stationary reference) from its reference [m].
        speed_limited: the push speed cap (Eq. 8) scaled the command down.
        wheel_saturated: a wheel limit scaled the command down.
    """

    left_m_s: float
    right_m_s: float
    v_m_s: float
    omega_rad_s: float
    error_m: float
    speed_limited: bool
    wheel_saturated: bool


def follow(x_m: float, y_m: float, psi_rad: float, ref: Reference, gains: FollowerGains) -> FollowerOutput:
    """Wheel speeds that drive the robot at (x, y, ψ) onto `ref`."""
    return FollowerOutput(
        *follow_values(
            x_m,
            y_m,
            psi_rad,
            ref.x_m,
            ref.y_m,
            ref.vx_m_s,
            ref.vy_m_s,
            ref.facing_rad,
            ref.facing_rate_rad_s,
            ref.reverse,
            ref.push,
            gains,
        )
    )


def follow_values(
    x_m: float,
    y_m: float,
    psi_rad: float,
    ref_x_m: float,
    ref_y_m: float,
    ref_vx_m_s: float,
    ref_vy_m_s: float,
    facing_rad: float,
    facing_rate_rad_s: float,
    reverse: bool,
    push: bool,
    gains: FollowerGains,
) -> tuple[float, float, float, float, float, bool, bool]:
    """`follow` on the reference's fields, returning the `FollowerOutput` fields as a tuple (the per-tick path)."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    k = gains.gain_per_s
    if ref_vx_m_s == 0.0 and ref_vy_m_s == 0.0 and not push:
        ex, ey = ref_x_m - x_m, ref_y_m - y_m
        v = k * (c * ex + s * ey)
        omega = facing_rate_rad_s + k * wrap_angle(facing_rad - psi_rad)
    else:
        ell = -gains.offset_m if reverse else gains.offset_m
        px, py = x_m + ell * c, y_m + ell * s
        fc, fs = math.cos(facing_rad), math.sin(facing_rad)
        pdx, pdy = ref_x_m + ell * fc, ref_y_m + ell * fs
        ex, ey = pdx - px, pdy - py
        # Feedforward of the point: the centre's velocity plus ℓ times the turning of the reference facing.
        ux = ref_vx_m_s - ell * facing_rate_rad_s * fs + k * ex
        uy = ref_vy_m_s + ell * facing_rate_rad_s * fc + k * ey
        v = c * ux + s * uy
        omega = (-s * ux + c * uy) / ell
    speed_limited = False
    if push and abs(v) > gains.push_speed_max_m_s:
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
    return left, right, v, omega, math.hypot(ex, ey), speed_limited, wheel_saturated
