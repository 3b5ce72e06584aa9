"""Open-loop execution of one primitive under the quasi-static mechanics, batched over samples.

The part's planned (sensed) pose defines the frame everything is expressed in: the robots are placed from
Table I in that frame, so a sample's true part pose at the start is its sensing offset (δx, δy, δθ). Each robot
then slides along its heading until it touches the true part (both contacts at t = 0, the paper's step 3) and
drives its straight line at v_j u_j + e_j(t) for the primitive's duration, where e_j is the piecewise-constant
velocity error, reflected whenever the robot's own tracking error exceeds E_d/2 (docs/physics.md §3.2: the robots
are position controlled, so each stays within E_d/2 of its line and their relative error within E_d).

Φ (paper Eqs. 8–10, docs/physics.md §3.1) is checked at every step in *every* solution. The first failure of a
sample names its cause; with `stop_on_failure` the sample then leaves the batch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.polygon import cast_disk
from geometry.se2 import transform_points
from messages.scenario import Scenario
from planner.phi_check import phi_violations, phi_violations_reference
from planner.primitives import PrimitiveGeometry
from planner.uncertainty import UncertaintySamples
from sim_backend.mechanics.stepper import (
    IMPLEMENTATIONS,
    ContactState,
    PartBatch,
    StepSettings,
    advance_pose,
    solve_state,
)
from sim_backend.mechanics.support_friction import support_loads

ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class StepTrace:
    """What one step saw, for the samples still in the batch (for inspection and plots).

    Attributes:
        step: step index.
        time_s: time at the start of the step [s].
        samples: `(M,)` indices of the samples in this step's batch.
        pose: `(M, 3)` part poses at the start of the step (planned start frame).
        robot_centres: `(M, 2, 2)` robot centres [m].
        robot_velocities: `(M, 2, 2)` robot velocities during the step [m/s].
        tracking_error: `(M, 2, 2)` each robot's position error relative to its nominal line [m].
        state: contact geometry and every solution at this step.
    """

    step: int
    time_s: float
    samples: NDArray[np.intp]
    pose: F64
    robot_centres: F64
    robot_velocities: F64
    tracking_error: F64
    state: ContactState


ObserverFn = Callable[[StepTrace], None]


class FailureCause(StrEnum):
    """Why a sample violates Φ, in the order causes are attributed when several occur at once."""

    NO_SOLUTION = "no_solution"  # the quasi-static problem has no solution (jamming)
    VERTEX = "vertex"  # a contact left its nominal edge or came within the clearance of an edge end
    CONTACT = "contact"  # Eq. 10: a normal force fell below λ_min in some solution
    FORCE = "force"  # Eq. 9: a contact force exceeded t_max in some solution
    SPEED = "speed"  # Eq. 8: the part moved too fast for the quasi-static assumption in some solution


CAUSES: tuple[FailureCause, ...] = tuple(FailureCause)


@dataclass(frozen=True)
class PhiLimits:
    """Φ's thresholds, resolved to the worst case over the friction range.

    The simulation runs at one μ_s (`mu_s_sim`); forces scale with μ_s, so Eq. 10 is checked at the smallest
    μ_s and Eq. 9 at the largest by scaling, and Eq. 8 uses the smallest μ_s.

    Attributes:
        lambda_min_N: Eq. 10 threshold [N].
        lambda_scale: μ_s,min / μ_s,sim.
        t_max_N: Eq. 9 limit [N].
        force_scale: μ_s,max / μ_s,sim.
        speed2_max: limit on |v_COM|² [m²/s²].
        spin_limit: limit on ρ_g ω² [m/s²].
        radius_of_gyration_m: ρ_g [m].
        vertex_clearance_m: required distance of each contact from its edge's ends [m].
    """

    lambda_min_N: float
    lambda_scale: float
    t_max_N: float
    force_scale: float
    speed2_max: float
    spin_limit: float
    radius_of_gyration_m: float
    vertex_clearance_m: float

    @classmethod
    def from_scenario(cls, scenario: Scenario, part: PartGeometry, mu_s_sim: float) -> PhiLimits:
        """Thresholds of `scenario` for a simulation run at μ_s = `mu_s_sim`."""
        phi, fr, er, g = scenario.phi, scenario.friction, scenario.errors, scenario.mechanics.g_m_s2
        c = phi.eq8_factor * (2.0 if phi.eq8_form == "energy" else 1.0)
        mu_min, mu_max = fr.mu_s_range
        return cls(
            lambda_min_N=phi.lambda_min_N,
            lambda_scale=mu_min / mu_s_sim,
            t_max_N=phi.t_max_N,
            force_scale=mu_max / mu_s_sim,
            speed2_max=c * er.E_t_m * g * mu_min,
            spin_limit=c * er.E_theta_rad * g * mu_min,
            radius_of_gyration_m=part.radius_of_gyration_m,
            vertex_clearance_m=phi.vertex_clearance_m,
        )


@dataclass(frozen=True)
class RolloutResult:
    """Per-sample outcome of a batched rollout.

    Attributes:
        final_pose: `(N, 3)` true part pose at the end, in the planned start frame (x [m], y [m], θ [rad]);
            for a sample stopped at its failure, the pose at that step.
        cause: `(N,)` index into `CAUSES` of the first Φ violation, −1 if Φ held throughout.
        failed_step: `(N,)` step of the first violation, −1 if none.
        max_force_N: `(N,)` largest contact force over the steps simulated, in all solutions, at μ_s,max [N].
        multi_solution_steps: `(N,)` steps with more than one distinct solution.
        solutions_max: `(N,)` most distinct solutions at one step.
        truncated_steps: `(N,)` steps where the solver hit its root-slot limit (solutions may be missing).
        steps: number of integration steps of the full primitive.
    """

    final_pose: F64
    cause: NDArray[np.int64]
    failed_step: NDArray[np.int64]
    max_force_N: F64
    multi_solution_steps: NDArray[np.int64]
    solutions_max: NDArray[np.int64]
    truncated_steps: NDArray[np.int64]
    steps: int

    @property
    def passed(self) -> NDArray[np.bool_]:
        """`(N,)` samples for which Φ held at every step."""
        return self.cause < 0

    @staticmethod
    def concatenate(parts: Sequence[RolloutResult]) -> RolloutResult:
        """The rollouts of consecutive sample ranges of one primitive as one (samples in the parts' order).

        Every sample's rollout depends on its own draws only, so this equals rolling out all of them at once.
        """
        if not parts or len({p.steps for p in parts}) != 1:
            msg = "rollouts to join must be of one primitive and distance (the same number of steps)"
            raise ValueError(msg)
        return RolloutResult(
            final_pose=np.concatenate([p.final_pose for p in parts]),
            cause=np.concatenate([p.cause for p in parts]),
            failed_step=np.concatenate([p.failed_step for p in parts]),
            max_force_N=np.concatenate([p.max_force_N for p in parts]),
            multi_solution_steps=np.concatenate([p.multi_solution_steps for p in parts]),
            solutions_max=np.concatenate([p.solutions_max for p in parts]),
            truncated_steps=np.concatenate([p.truncated_steps for p in parts]),
            steps=parts[0].steps,
        )


def step_times(duration_s: float, dt_s: float) -> F64:
    """Step lengths covering `duration_s` with steps of `dt_s` (the last one shorter when needed)."""
    n = max(1, math.ceil(duration_s / dt_s - 1e-9))
    h = np.full(n, dt_s)
    h[-1] = duration_s - dt_s * (n - 1)
    return h


def simulate_primitive(
    scenario: Scenario,
    part: PartGeometry,
    prim: PrimitiveGeometry,
    samples: UncertaintySamples,
    distance_m: float,
    mu_s_sim: float,
    *,
    stop_on_failure: bool = True,
    progress: ProgressFn | None = None,
    observer: ObserverFn | None = None,
) -> RolloutResult:
    """Push with primitive `prim` for robot travel `distance_m`, for every sample at once.

    Args:
        scenario: the cell (mechanics settings, errors, Φ thresholds).
        part: part geometry.
        prim: the primitive.
        samples: supports, μ_c, sensing offsets and velocity errors, one per sample.
        distance_m: robot travel d [m].
        mu_s_sim: part–floor friction coefficient used in the simulation (forces are rescaled to the worst
            case of the range for Φ; see `PhiLimits`).
        stop_on_failure: drop a sample from the batch at its first Φ violation.
        progress: called as progress(step, steps) after each step.
        observer: called with a `StepTrace` at every step (before the state advances).
    """
    mech, er = scenario.mechanics, scenario.errors
    n = samples.count
    limits = PhiLimits.from_scenario(scenario, part, mu_s_sim)
    weight = part.mass_kg * mech.g_m_s2
    loads = support_loads(samples.supports_body, weight)
    batch = PartBatch(
        vertices_body=part.vertices,
        supports_body=samples.supports_body,
        support_friction_N=mu_s_sim * loads,
        mu_c=samples.mu_c,
    )
    settings = StepSettings(
        dt_s=mech.dt_s,
        robot_radius_m=scenario.robot.radius_m,
        contact_gap_m=mech.contact_gap_m,
        smoothing=mech.smoothing,
        length_scale_m=part.circumradius_m,
        implementation=IMPLEMENTATIONS[mech.implementation],
    )
    # The Φ check of the same implementation as the mechanics (the compiled kernel or its numpy reference).
    phi = phi_violations_reference if mech.implementation == "reference" else phi_violations
    radius = scenario.robot.radius_m
    heading = prim.headings  # (2, 2), planned frame
    speed_vec = prim.speeds[:, None] * heading  # nominal robot velocities

    # Place the robots from the plan, then slide each along its heading until it touches the true part.
    pose = samples.offsets.copy()
    verts = transform_points(pose, part.vertices[None])
    backoff = 2.0 * (er.E_t_m + er.E_theta_rad * part.circumradius_m) + radius
    centres = np.empty((n, 2, 2))
    missed = np.zeros(n, dtype=bool)
    for j in range(2):
        start = np.broadcast_to(prim.start_centres[j] - backoff * heading[j], (n, 2))
        travel = cast_disk(verts, start, np.broadcast_to(heading[j], (n, 2)), radius)
        missed |= ~np.isfinite(travel)
        centres[:, j] = start + np.where(np.isfinite(travel), travel, backoff)[:, None] * heading[j]

    h_steps = step_times(prim.duration_s(distance_m), mech.dt_s)
    cause = np.full(n, -1, dtype=np.int64)
    failed_step = np.full(n, -1, dtype=np.int64)
    cause[missed] = CAUSES.index(FailureCause.CONTACT)
    failed_step[missed] = 0
    max_force = np.zeros(n)
    multi = np.zeros(n, dtype=np.int64)
    sol_max = np.zeros(n, dtype=np.int64)
    truncated = np.zeros(n, dtype=np.int64)
    final_pose = pose.copy()

    alive = np.flatnonzero(~missed) if stop_on_failure else np.arange(n)
    pose = pose[alive]
    centres = centres[alive]
    part_b = batch.take(alive)
    velocity = samples.velocity.take(alive)
    track = np.zeros((alive.size, 2, 2))  # each robot's position error relative to its nominal line
    segment = np.zeros((alive.size, 2), dtype=np.int64)
    error = velocity.vectors[:, :, 0, :].copy()
    previous: F64 | None = None
    warm: F64 | None = None
    t = 0.0
    half_band = 0.5 * er.E_d_m
    for k, h in enumerate(h_steps):
        if alive.size == 0:
            break
        # Piecewise-constant velocity error: a new segment replaces the (possibly reflected) current value.
        seg_now = np.sum(velocity.switch_s <= t + 1e-12, axis=-1) - 1
        changed = seg_now != segment
        if np.any(changed):
            fresh = np.take_along_axis(velocity.vectors, seg_now[..., None, None], axis=2)[:, :, 0, :]
            error = np.where(changed[..., None], fresh, error)
            segment = seg_now
        dist = np.hypot(track[..., 0], track[..., 1])
        outward = np.sum(error * track, axis=-1) > 0.0
        reflect = (dist > half_band) & outward
        if np.any(reflect):
            unit = track / np.maximum(dist, 1e-300)[..., None]
            mirrored = error - 2.0 * np.sum(error * unit, axis=-1)[..., None] * unit
            error = np.where(reflect[..., None], mirrored, error)
        robot_vel = speed_vec[None] + error
        step_settings = settings if h == settings.dt_s else dataclasses.replace(settings, dt_s=float(h))
        state = solve_state(pose, centres, robot_vel, part_b, step_settings, previous, warm)
        if observer is not None:
            observer(StepTrace(k, t, alive.copy(), pose.copy(), centres.copy(), robot_vel.copy(), track.copy(), state))
        step_cause, force = phi(state.solutions, state.geometry, prim.edges, prim.edge_lengths, limits)
        count = state.solutions.count()
        max_force[alive] = np.maximum(max_force[alive], force)
        multi[alive] += count > 1
        sol_max[alive] = np.maximum(sol_max[alive], count)
        truncated[alive] += state.solutions.truncated
        new_fail = (step_cause >= 0) & (cause[alive] < 0)
        cause[alive[new_fail]] = step_cause[new_fail]
        failed_step[alive[new_fail]] = k
        pose = advance_pose(pose, state.twist, float(h))
        centres = centres + robot_vel * h
        track = track + error * h
        previous = state.twist
        warm = state.solutions.plane_twists
        t += float(h)
        if stop_on_failure and np.any(new_fail):
            final_pose[alive[new_fail]] = pose[new_fail]
            keep = ~new_fail
            alive, pose, centres, track = alive[keep], pose[keep], centres[keep], track[keep]
            segment, error, previous, warm = segment[keep], error[keep], previous[keep], warm[keep]
            part_b = part_b.take(np.flatnonzero(keep))
            velocity = velocity.take(np.flatnonzero(keep))
        if progress is not None:
            progress(k + 1, len(h_steps))
    final_pose[alive] = pose
    return RolloutResult(
        final_pose=final_pose,
        cause=cause,
        failed_step=failed_step,
        max_force_N=max_force,
        multi_solution_steps=multi,
        solutions_max=sol_max,
        truncated_steps=truncated,
        steps=len(h_steps),
    )
