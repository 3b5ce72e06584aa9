"""The crosscheck of one primitive: the quasi-static rollout and MuJoCo pushed along the same robot paths, their
final part poses compared.

The quasi-static rollout (`planner.rollout.simulate_primitive`) runs at the primitive's own speeds: its outcome
does not depend on speed (the quasi-static mechanics is rate-independent), and its robot paths (the placement
by `cast_disk`, the velocity errors of a sample) are read from it step by step. MuJoCo then drives its robots
along exactly those paths, `speed_scale` times faster, so the robot travel is the same and only the mechanics
differ: at the primitives' speeds the part's inertia is small beside its support friction and the two should
agree; pushed faster, the part's momentum carries it on and they part ways.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from crosscheck.engine import MujocoPush, RobotPaths, run_push
from crosscheck.mjcf import ModelSettings, PushSetup
from geometry.linalg import F64
from messages.scenario import Scenario
from planner.primitives import scenario_primitive
from planner.rollout import CAUSES, StepTrace, simulate_primitive
from planner.uncertainty import UncertaintySamples, draw_uncertainty, nominal_uncertainty, primitive_rng

DEFAULT_POSITION_TOLERANCE_M = 0.01
"""|Δpos| beyond which the engines disagree: half of E_t (the paper's 2 cm sensing error), the accuracy a lab
would read the outcome to (docs/crosscheck.md, "Tolerance")."""
DEFAULT_ANGLE_TOLERANCE_RAD = math.radians(1.0)
"""|Δθ| beyond which they disagree: a fifth of E_θ (5°)."""


@dataclass(frozen=True)
class Tolerance:
    """How far the final poses of the two engines may differ and still agree.

    Attributes:
        position_m: on |Δ(x, y)| [m].
        angle_rad: on |Δθ| [rad].
    """

    position_m: float = DEFAULT_POSITION_TOLERANCE_M
    angle_rad: float = DEFAULT_ANGLE_TOLERANCE_RAD


@dataclass(frozen=True)
class SampleComparison:
    """One push in both engines.

    Attributes:
        sample: index of the sample (0 for the nominal push).
        quasi_static: (x [m], y [m], θ [rad]) final pose of the quasi-static rollout, planned start frame.
        phi_failure: the quasi-static rollout's first Φ violation (a cause of `planner.rollout.CAUSES`), or None.
        mujoco: the same pose from MuJoCo, the part at rest after the push.
        mujoco_release: MuJoCo's pose when the robots stop (before the part coasts).
        coast_s: how long the part coasted after the robots stopped [s].
        rested: the part came to rest in MuJoCo (else its pose is read at `ModelSettings.coast_max_s`).
        max_tilt_rad: the part's largest tilt in MuJoCo [rad].
        delta_position_m: |Δ(x, y)| [m].
        delta_angle_rad: |Δθ| [rad].
        agrees: both within the tolerance.
    """

    sample: int
    quasi_static: tuple[float, float, float]
    phi_failure: str | None
    mujoco: tuple[float, float, float]
    mujoco_release: tuple[float, float, float]
    coast_s: float
    rested: bool
    max_tilt_rad: float
    delta_position_m: float
    delta_angle_rad: float
    agrees: bool

    def to_json(self) -> dict[str, Any]:
        """The record of one push (poses as [x m, y m, θ deg])."""

        def pose(p: tuple[float, float, float]) -> list[float]:
            return [p[0], p[1], math.degrees(p[2])]

        return {
            "sample": self.sample,
            "quasi_static": pose(self.quasi_static),
            "phi_failure": self.phi_failure,
            "mujoco": pose(self.mujoco),
            "mujoco_release": pose(self.mujoco_release),
            "coast_s": self.coast_s,
            "rested": self.rested,
            "max_tilt_deg": math.degrees(self.max_tilt_rad),
            "delta_position_cm": 100.0 * self.delta_position_m,
            "delta_angle_deg": math.degrees(self.delta_angle_rad),
            "agrees": self.agrees,
        }


@dataclass(frozen=True)
class PrimitiveComparison:
    """The crosscheck of one primitive.

    Attributes:
        primitive: its name.
        distance_m: robot travel d [m].
        speed_m_s: mean robot speed in MuJoCo (the primitive's, times the speed scale) [m/s].
        speed_scale: the speed scale K.
        nominal: the push is the nominal one (no uncertainty), else `samples` are draws of the uncertainty set.
        samples: every push compared.
    """

    primitive: str
    distance_m: float
    speed_m_s: float
    speed_scale: float
    nominal: bool
    samples: tuple[SampleComparison, ...]

    @property
    def differing(self) -> int:
        """Pushes outside the tolerance."""
        return sum(not s.agrees for s in self.samples)

    @property
    def agrees(self) -> bool:
        """Every push within the tolerance."""
        return self.differing == 0

    def worst(self, tolerance: Tolerance) -> SampleComparison:
        """The push furthest outside (or least inside) the tolerance, by the larger of its two ratios."""
        return max(
            self.samples,
            key=lambda s: max(s.delta_position_m / tolerance.position_m, s.delta_angle_rad / tolerance.angle_rad),
        )

    def to_json(self, tolerance: Tolerance) -> dict[str, Any]:
        """The `tandem crosscheck --json` record of this primitive."""
        worst = self.worst(tolerance)
        return {
            "primitive": self.primitive,
            "distance_m": self.distance_m,
            "speed_m_s": self.speed_m_s,
            "speed_scale": self.speed_scale,
            "nominal": self.nominal,
            "agrees": self.agrees,
            "differing": self.differing,
            "max_delta_position_cm": 100.0 * max(s.delta_position_m for s in self.samples),
            "max_delta_angle_deg": math.degrees(max(s.delta_angle_rad for s in self.samples)),
            "worst_sample": worst.sample,
            "samples": [s.to_json() for s in self.samples],
        }


class _PathRecorder:
    """A `planner.rollout` observer that keeps every sample's robot centres at each step's start."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.times: list[float] = []
        self.centres: list[F64] = []
        self.velocities: list[F64] = []
        self.last_step_s = 0.0

    def __call__(self, trace: StepTrace) -> None:
        if trace.samples.size != self.count:
            msg = "the rollout dropped samples: it must run with stop_on_failure=False"
            raise AssertionError(msg)
        if self.times:
            self.last_step_s = trace.time_s - self.times[-1]
        self.times.append(trace.time_s)
        self.centres.append(trace.robot_centres.copy())
        self.velocities.append(trace.robot_velocities.copy())

    def paths(self, duration_s: float) -> list[RobotPaths]:
        """Each sample's robot paths, the last step's end included."""
        times = np.array([*self.times, duration_s])
        last = self.centres[-1] + self.velocities[-1] * (duration_s - self.times[-1])
        stacked = np.stack([*self.centres, last])  # (K + 1, N, 2, 2)
        return [RobotPaths(times_s=times, centres=stacked[:, i]) for i in range(self.count)]


ProgressFn = Callable[[int, int], None]


def crosscheck_primitive(
    scenario: Scenario,
    primitive: str,
    speed_scale: float = 1.0,
    samples: int | None = None,
    seed: int = 0,
    distance_m: float | None = None,
    tolerance: Tolerance | None = None,
    settings: ModelSettings | None = None,
    progress: ProgressFn | None = None,
) -> PrimitiveComparison:
    """Push primitive `primitive` of `scenario` in both engines and compare the final poses.

    Args:
        scenario: the cell.
        primitive: the primitive's name.
        speed_scale: K: MuJoCo's robots drive K times the primitive's speeds, for the same travel.
        samples: None: the nominal push (nominal supports, μ_s, μ_c; no sensing or velocity error); N: the first
            N draws of `tandem verify --seed S` for this primitive, each pushed at the nominal μ_s.
        seed: the seed of the draws.
        distance_m: robot travel d; the primitive's own when None.
        tolerance: what agreeing means; `Tolerance()` when None.
        settings: the MuJoCo model's settings; `ModelSettings()` when None.
        progress: called as progress(done, total) after each MuJoCo push.

    Raises:
        KeyError: unknown primitive.
        ValueError: a speed scale or distance that is not > 0, or samples < 1.
    """
    if not (speed_scale > 0.0 and math.isfinite(speed_scale)):
        msg = f"speed scale must be > 0, got {speed_scale}"
        raise ValueError(msg)
    if samples is not None and samples < 1:
        msg = f"samples must be at least 1, got {samples}"
        raise ValueError(msg)
    tol = tolerance or Tolerance()
    part, prim = scenario_primitive(scenario, primitive)
    d = prim.distance_m if distance_m is None else distance_m
    if not (d > 0.0 and math.isfinite(d)):
        msg = f"distance must be > 0 m, got {d}"
        raise ValueError(msg)
    duration = prim.duration_s(d)
    mu_s = scenario.friction.mu_s_nominal
    draws: UncertaintySamples = (
        nominal_uncertainty(scenario, part)
        if samples is None
        else draw_uncertainty(scenario, part, samples, duration, primitive_rng(seed, primitive))
    )
    # Φ judged at the nominal μ_s alone, as `tandem rollout --nominal` does; Φ does not change the path here.
    at_nominal = dataclasses.replace(scenario, friction=dataclasses.replace(scenario.friction, mu_s_range=(mu_s, mu_s)))
    recorder = _PathRecorder(draws.count)
    rollout = simulate_primitive(at_nominal, part, prim, draws, d, mu_s, stop_on_failure=False, observer=recorder)
    paths = recorder.paths(duration)
    results = []
    for i in range(draws.count):
        scaled = RobotPaths(times_s=paths[i].times_s / speed_scale, centres=paths[i].centres)
        setup = PushSetup(
            part_pose=draws.offsets[i],
            supports_body=draws.supports_body[i],
            mu_s=mu_s,
            mu_c=float(draws.mu_c[i]),
            robot_starts=scaled.centres[0],
        )
        push = run_push(part, scenario.robot.radius_m, scenario.mechanics.g_m_s2, setup, scaled, settings)
        results.append(_compared(i, rollout.final_pose[i], int(rollout.cause[i]), push, tol))
        if progress is not None:
            progress(i + 1, draws.count)
    return PrimitiveComparison(
        primitive=primitive,
        distance_m=d,
        speed_m_s=prim.speed * speed_scale,
        speed_scale=speed_scale,
        nominal=samples is None,
        samples=tuple(results),
    )


def _pose(p: F64) -> tuple[float, float, float]:
    return float(p[0]), float(p[1]), float(p[2])


def _compared(index: int, quasi_static: F64, cause: int, push: MujocoPush, tol: Tolerance) -> SampleComparison:
    dpos = math.hypot(push.final_pose[0] - quasi_static[0], push.final_pose[1] - quasi_static[1])
    # Both angles are unwrapped from the same start, so a turn of more than π still counts.
    dtheta = abs(float(push.final_pose[2] - quasi_static[2]))
    return SampleComparison(
        sample=index,
        quasi_static=_pose(quasi_static),
        phi_failure=None if cause < 0 else CAUSES[cause].value,
        mujoco=_pose(push.final_pose),
        mujoco_release=_pose(push.release_pose),
        coast_s=push.coast_s,
        rested=push.rested,
        max_tilt_rad=push.max_tilt_rad,
        delta_position_m=dpos,
        delta_angle_rad=dtheta,
        agrees=dpos <= tol.position_m and dtheta <= tol.angle_rad,
    )
